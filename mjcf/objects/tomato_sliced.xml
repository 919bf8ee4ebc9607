<!-- tomato_sliced: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="tomato_sliced_visual" class="visual" mesh="tomato_sliced" material="tomato_flesh"/>
  <geom name="tomato_sliced_collision" class="collision" type="box" size="0.05 0.04 0.01" pos="0 0 0.01"/>
</mujoco>

<!-- potato_sliced: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="potato_sliced_visual" class="visual" mesh="potato_sliced" material="potato_flesh"/>
  <geom name="potato_sliced_collision" class="collision" type="box" size="0.06 0.035 0.008" pos="0 0 0.008"/>
</mujoco>

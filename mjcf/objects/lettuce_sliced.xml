<!-- lettuce_sliced: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="lettuce_sliced_visual" class="visual" mesh="lettuce_sliced" material="lettuce_cut"/>
  <geom name="lettuce_sliced_collision" class="collision" type="box" size="0.08 0.07 0.025" pos="0 0 0.025"/>
</mujoco>

<!-- lettuce: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="lettuce_visual" class="visual" mesh="lettuce" material="lettuce_green"/>
  <geom name="lettuce_collision" class="collision" type="sphere" size="0.065" pos="0 0 0.065"/>
</mujoco>

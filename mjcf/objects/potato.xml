<!-- potato: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="potato_visual" class="visual" mesh="potato" material="potato_brown"/>
  <geom name="potato_collision" class="collision" type="box" size="0.048 0.03 0.027" pos="0 0 0.027"/>
</mujoco>

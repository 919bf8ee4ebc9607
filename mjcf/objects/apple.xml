<!-- apple: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="apple_visual" class="visual" mesh="apple" material="apple_red"/>
  <geom name="apple_stem_visual" class="visual" mesh="apple_stem" material="stem_brown"/>
  <geom name="apple_collision" class="collision" type="sphere" size="0.039" pos="0 0 0.039"/>
</mujoco>

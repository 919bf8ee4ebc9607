<!-- apple_sliced: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="apple_sliced_visual" class="visual" mesh="apple_sliced" material="apple_flesh"/>
  <geom name="apple_sliced_skin_visual" class="visual" mesh="apple_sliced_skin" material="apple_red"/>
  <geom name="apple_sliced_collision" class="collision" type="box" size="0.045 0.045 0.015" pos="0 0 0.015"/>
</mujoco>

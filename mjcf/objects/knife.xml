<!-- knife: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="knife_blade_visual" class="visual" mesh="knife_blade" material="silver"/>
  <geom name="knife_handle_visual" class="visual" mesh="knife_handle" material="knife_yellow"/>
  <geom name="knife_collision" class="collision" type="box" size="0.135 0.017 0.009" pos="0 0 0.009"/>
</mujoco>

<!-- spatula: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="spatula_head_visual" class="visual" mesh="spatula_head" material="black"/>
  <geom name="spatula_handle_visual" class="visual" mesh="spatula_handle" material="wood"/>
  <geom name="spatula_collision" class="collision" type="box" size="0.145 0.03 0.008" pos="0 0 0.008"/>
</mujoco>

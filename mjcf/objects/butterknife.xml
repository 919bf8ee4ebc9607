<!-- butterknife: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="butterknife_visual" class="visual" mesh="butterknife" material="silver"/>
  <geom name="butterknife_collision" class="collision" type="box" size="0.1 0.012 0.006" pos="0 0 0.006"/>
</mujoco>

<!-- fork: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="fork_visual" class="visual" mesh="fork" material="silver"/>
  <geom name="fork_collision" class="collision" type="box" size="0.09 0.015 0.006" pos="0 0 0.006"/>
</mujoco>

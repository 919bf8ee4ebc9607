<!-- spoon: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="spoon_visual" class="visual" mesh="spoon" material="silver"/>
  <geom name="spoon_collision" class="collision" type="box" size="0.085 0.018 0.006" pos="0 0 0.006"/>
</mujoco>

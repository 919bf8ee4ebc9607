<!-- bread_sliced: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="bread_sliced_visual" class="visual" mesh="bread_sliced" material="bread_crumb"/>
  <geom name="bread_sliced_collision" class="collision" type="box" size="0.14 0.06 0.045" pos="0 0 0.045"/>
</mujoco>

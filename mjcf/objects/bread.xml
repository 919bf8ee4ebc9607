<!-- bread: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="bread_visual" class="visual" mesh="bread" material="bread_crust"/>
  <geom name="bread_collision" class="collision" type="box" size="0.13 0.06 0.05" pos="0 0 0.05"/>
</mujoco>

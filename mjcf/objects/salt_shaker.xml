<!-- salt_shaker: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="salt_shaker_visual" class="visual" mesh="shaker_body" material="salt_white"/>
  <geom name="salt_shaker_cap_visual" class="visual" mesh="shaker_cap" material="silver"/>
  <geom name="salt_shaker_collision" class="collision" type="cylinder" size="0.02 0.0475" pos="0 0 0.0475"/>
</mujoco>

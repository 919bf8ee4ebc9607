<!-- pot: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="pot_visual" class="visual" mesh="pot_body" material="steel"/>
  <geom name="pot_handles_visual" class="visual" mesh="pot_handles" material="black"/>
  <geom name="pot_collision_bottom" class="collision" type="cylinder" size="0.105 0.005" pos="0 0 0.005"/>
  <geom name="pot_wall0" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="0.1060 0.0000 0.0650" euler="0 0 0.0"/>
  <geom name="pot_wall1" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="0.0858 0.0623 0.0650" euler="0 0 36.0"/>
  <geom name="pot_wall2" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="0.0328 0.1008 0.0650" euler="0 0 72.0"/>
  <geom name="pot_wall3" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="-0.0328 0.1008 0.0650" euler="0 0 108.0"/>
  <geom name="pot_wall4" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="-0.0858 0.0623 0.0650" euler="0 0 144.0"/>
  <geom name="pot_wall5" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="-0.1060 0.0000 0.0650" euler="0 0 180.0"/>
  <geom name="pot_wall6" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="-0.0858 -0.0623 0.0650" euler="0 0 216.0"/>
  <geom name="pot_wall7" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="-0.0328 -0.1008 0.0650" euler="0 0 252.0"/>
  <geom name="pot_wall8" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="0.0328 -0.1008 0.0650" euler="0 0 288.0"/>
  <geom name="pot_wall9" class="collision" type="box" size="0.0040 0.0364 0.0650" pos="0.0858 -0.0623 0.0650" euler="0 0 324.0"/>
  <site name="pot_region" class="region" size="0.1 0.1 0.08" pos="0 0 0.08"/>
</mujoco>

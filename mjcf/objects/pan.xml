<!-- pan: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="pan_visual" class="visual" mesh="pan_body" material="black"/>
  <geom name="pan_handle_visual" class="visual" mesh="pan_handle" material="black"/>
  <geom name="pan_collision_bottom" class="collision" type="cylinder" size="0.125 0.004" pos="0 0 0.004"/>
  <geom name="pan_collision_handle" class="collision" type="box" size="0.09 0.012 0.008" pos="-0.22 0 0.035"/>
  <geom name="pan_wall0" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="0.1260 0.0000 0.0250" euler="0 0 0.0"/>
  <geom name="pan_wall1" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="0.1019 0.0741 0.0250" euler="0 0 36.0"/>
  <geom name="pan_wall2" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="0.0389 0.1198 0.0250" euler="0 0 72.0"/>
  <geom name="pan_wall3" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="-0.0389 0.1198 0.0250" euler="0 0 108.0"/>
  <geom name="pan_wall4" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="-0.1019 0.0741 0.0250" euler="0 0 144.0"/>
  <geom name="pan_wall5" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="-0.1260 0.0000 0.0250" euler="0 0 180.0"/>
  <geom name="pan_wall6" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="-0.1019 -0.0741 0.0250" euler="0 0 216.0"/>
  <geom name="pan_wall7" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="-0.0389 -0.1198 0.0250" euler="0 0 252.0"/>
  <geom name="pan_wall8" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="0.0389 -0.1198 0.0250" euler="0 0 288.0"/>
  <geom name="pan_wall9" class="collision" type="box" size="0.0040 0.0429 0.0250" pos="0.1019 -0.0741 0.0250" euler="0 0 324.0"/>
  <site name="pan_region" class="region" size="0.12 0.12 0.05" pos="0 0 0.05"/>
</mujoco>

<!-- plate: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="plate_visual" class="visual" mesh="plate" material="plate_dark"/>
  <geom name="plate_collision_bottom" class="collision" type="cylinder" size="0.1 0.004" pos="0 0 0.004"/>
  <geom name="plate_wall0" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="0.1100 0.0000 0.0110" euler="0 0 0.0"/>
  <geom name="plate_wall1" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="0.0778 0.0778 0.0110" euler="0 0 45.0"/>
  <geom name="plate_wall2" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="0.0000 0.1100 0.0110" euler="0 0 90.0"/>
  <geom name="plate_wall3" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="-0.0778 0.0778 0.0110" euler="0 0 135.0"/>
  <geom name="plate_wall4" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="-0.1100 0.0000 0.0110" euler="0 0 180.0"/>
  <geom name="plate_wall5" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="-0.0778 -0.0778 0.0110" euler="0 0 225.0"/>
  <geom name="plate_wall6" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="-0.0000 -0.1100 0.0110" euler="0 0 270.0"/>
  <geom name="plate_wall7" class="collision" type="box" size="0.0060 0.0476 0.0110" pos="0.0778 -0.0778 0.0110" euler="0 0 315.0"/>
  <site name="plate_region" class="region" size="0.11 0.11 0.06" pos="0 0 0.06"/>
</mujoco>

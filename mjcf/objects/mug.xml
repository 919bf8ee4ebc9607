<!-- mug: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="mug_visual" class="visual" mesh="mug" material="mug_blue"/>
  <geom name="mug_collision" class="collision" type="cylinder" size="0.04 0.0475" pos="0 0 0.0475"/>
</mujoco>

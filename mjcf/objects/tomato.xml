<!-- tomato: geoms of one movable body; origin at the bottom centre -->
<mujoco>
  <geom name="tomato_visual" class="visual" mesh="tomato" material="tomato_red"/>
  <geom name="tomato_stem_visual" class="visual" mesh="tomato_stem" material="leaf_green"/>
  <geom name="tomato_collision" class="collision" type="sphere" size="0.032" pos="0 0 0.032"/>
</mujoco>

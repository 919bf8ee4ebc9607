<mujoco>
  <asset>
    <texture name="floor_tiles" type="2d" file="floor_tiles.png"/>
    <texture name="wall_paint" type="2d" file="wall_paint.png"/>
    <texture name="granite" type="2d" file="granite.png"/>
    <texture name="wood" type="2d" file="wood.png"/>
    <material name="floor" texture="floor_tiles" texrepeat="5 4" texuniform="false" specular="0.1"/>
    <material name="wall" texture="wall_paint" texrepeat="2 1" specular="0"/>
    <material name="ceiling" rgba="0.95 0.95 0.93 1" specular="0"/>
    <material name="countertop" texture="granite" texrepeat="2 1" specular="0.2"/>
    <material name="wood" texture="wood" texrepeat="1 1" specular="0.1"/>
    <material name="cabinet" rgba="0.92 0.9 0.85 1" specular="0.1"/>
    <material name="steel" rgba="0.72 0.72 0.75 1" specular="0.5" shininess="0.6"/>
    <material name="chrome" rgba="0.82 0.82 0.86 1" specular="0.8" shininess="0.8"/>
    <material name="silver" rgba="0.8 0.8 0.82 1" specular="0.7" shininess="0.7"/>
    <material name="black" rgba="0.1 0.1 0.1 1" specular="0.3"/>
    <material name="dark_glass" rgba="0.05 0.05 0.08 1" specular="0.6"/>
    <material name="grey" rgba="0.5 0.5 0.52 1" specular="0.2"/>
    <material name="white" rgba="0.96 0.96 0.96 1" specular="0.2"/>
    <material name="table_white" rgba="0.98 0.98 0.98 1" specular="0.1"/>
    <material name="apple_red" rgba="0.75 0.08 0.08 1" specular="0.4"/>
    <material name="stem_brown" rgba="0.4 0.25 0.1 1"/>
    <material name="apple_flesh" rgba="0.95 0.9 0.7 1"/>
    <material name="bread_crust" rgba="0.7 0.45 0.2 1" specular="0.05"/>
    <material name="bread_crumb" rgba="0.93 0.85 0.65 1" specular="0.05"/>
    <material name="tomato_red" rgba="0.9 0.15 0.1 1" specular="0.5"/>
    <material name="tomato_flesh" rgba="0.9 0.3 0.2 1"/>
    <material name="leaf_green" rgba="0.2 0.6 0.15 1"/>
    <material name="potato_brown" rgba="0.6 0.45 0.25 1" specular="0.05"/>
    <material name="potato_flesh" rgba="0.95 0.9 0.6 1"/>
    <material name="lettuce_green" rgba="0.35 0.7 0.2 1" specular="0.1"/>
    <material name="lettuce_cut" rgba="0.5 0.8 0.3 1"/>
    <material name="knife_yellow" rgba="0.95 0.8 0.1 1" specular="0.3"/>
    <material name="plate_dark" rgba="0.15 0.15 0.2 1" specular="0.4"/>
    <material name="salt_white" rgba="0.97 0.97 0.97 1"/>
    <material name="pepper_black" rgba="0.08 0.08 0.08 1"/>
    <material name="mug_blue" rgba="0.2 0.4 0.8 1" specular="0.3"/>
    <material name="robot" rgba="0.85 0.85 0.88 1"/>
    <material name="hand" rgba="0.8 0.8 0.8 1"/>
    <!-- appliance indicators; the sim recolours these geoms when a state changes -->
    <material name="indicator_off" rgba="0.15 0.15 0.15 1"/>
    <material name="water" rgba="0.4 0.6 1 0.7"/>
  </asset>
</mujoco>

<!-- Floor, walls, ceiling and lights of the 5 m x 4 m room (x east, y north), and the storage
     platform under the floor where objects wait while out of the world (whole foods after slicing,
     their slices before). The floor is a box, not a plane, so the storage below it is reachable. -->
<mujoco>
  <light name="sun" directional="true" castshadow="false" pos="2.5 2 3" dir="0.2 0.3 -1" diffuse="0.55 0.55 0.52" specular="0.1 0.1 0.1"/>
  <geom name="floor" type="box" size="2.5 2 0.05" pos="2.5 2 -0.05" material="floor" group="2" condim="3" friction="0.9 0.02 0.002"/>
  <geom name="wall_south" type="box" size="2.6 0.05 1.3" pos="2.5 -0.05 1.3" material="wall" group="2"/>
  <geom name="wall_north" type="box" size="2.6 0.05 1.3" pos="2.5 4.05 1.3" material="wall" group="2"/>
  <geom name="wall_west" type="box" size="0.05 2.1 1.3" pos="-0.05 2 1.3" material="wall" group="2"/>
  <geom name="wall_east" type="box" size="0.05 2.1 1.3" pos="5.05 2 1.3" material="wall" group="2"/>
  <geom name="ceiling" type="box" size="2.6 2.1 0.05" pos="2.5 2 2.65" material="ceiling" group="2" contype="0" conaffinity="0"/>
  <geom name="storage_platform" type="box" size="2.5 0.5 0.05" pos="2.5 0.5 -2.05" rgba="0.3 0.3 0.3 1" group="3"/>
  <camera name="overview" pos="4.9 0.1 2.5" xyaxes="0.633 0.774 0 -0.301 0.246 0.921" fovy="70"/>
</mujoco>

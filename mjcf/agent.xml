<!-- The kinematic mobile base. Both bodies are mocap bodies that the sim moves on the grid:
     "base" carries the robot's body (geom group 4: seen only by the video cameras) and the
     over-the-shoulder camera; "head" carries the egocentric camera (pitched by look up/down)
     and the hand that holds picked objects through a weld equality. -->
<mujoco>
  <body name="base" mocap="true" pos="2 2 0">
    <geom name="robot_body_visual" class="robot" mesh="robot_body" material="robot"/>
    <camera name="over_shoulder" pos="-1.3 0 2.1" xyaxes="0 -1 0 0.57 0 0.82" fovy="65"/>
  </body>
  <body name="head" mocap="true" pos="2 2 1.5">
    <camera name="egocentric" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="60"/>
    <body name="hand" pos="0.42 -0.13 -0.2">
      <geom name="robot_hand_visual" class="visual" mesh="robot_hand" material="hand" pos="-0.06 0 0"/>
      <site name="grip" pos="0.02 0 0" size="0.005" group="5"/>
    </body>
  </body>
</mujoco>

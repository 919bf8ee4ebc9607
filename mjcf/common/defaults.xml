<mujoco>
  <default>
    <default class="visual">
      <geom type="mesh" contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <default class="visual_box">
      <geom type="box" contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <default class="collision">
      <geom group="3" contype="1" conaffinity="1" condim="4" friction="0.9 0.02 0.002" solref="0.004 1" solimp="0.95 0.99 0.001" density="600" rgba="0.2 0.6 0.2 0.3"/>
    </default>
    <default class="fixture_collision">
      <geom type="box" group="3" contype="1" conaffinity="1" condim="3" friction="0.9 0.02 0.002" solref="0.004 1" solimp="0.95 0.99 0.001" rgba="0.6 0.2 0.2 0.3"/>
    </default>
    <default class="region">
      <site type="box" group="5" rgba="0 0 1 0.2"/>
    </default>
    <default class="robot">
      <geom type="mesh" contype="0" conaffinity="0" group="4" density="0"/>
    </default>
  </default>
</mujoco>

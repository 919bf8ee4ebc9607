<!-- The kitchen: one canonical layout, 5 m x 4 m, x east, y north. Each fixture and object
     is one body whose geoms come from its own file; shared options, materials, meshes and
     default classes come from common/. Generated meshes live in ../assets (scripts/build_assets.py). -->
<mujoco model="kitchen">
  <include file="common/options.xml"/>
  <include file="common/materials.xml"/>
  <include file="common/meshes.xml"/>
  <include file="common/defaults.xml"/>
  <worldbody>
    <include file="room.xml"/>
    <include file="agent.xml"/>
    <body name="counter_back_left" pos="0.3 3.7 0" euler="0 0 0"><include file="fixtures/counter_060.xml"/></body>
    <body name="sink" pos="0.9 3.7 0" euler="0 0 0"><include file="fixtures/sink.xml"/></body>
    <body name="faucet" pos="0.9 3.93 0.9" euler="0 0 0"><include file="fixtures/faucet.xml"/></body>
    <body name="counter_back_middle" pos="1.45 3.7 0" euler="0 0 0"><include file="fixtures/counter_050.xml"/></body>
    <body name="stove" pos="2.075 3.675 0" euler="0 0 0"><include file="fixtures/stove.xml"/></body>
    <body name="counter_back_right" pos="2.675 3.7 0" euler="0 0 0"><include file="fixtures/counter_045.xml"/></body>
    <body name="fridge" pos="3.45 3.65 0" euler="0 0 0"><include file="fixtures/fridge.xml"/></body>
    <body name="counter_left" pos="0.3 2.3 0" euler="0 0 90"><include file="fixtures/counter_220.xml"/></body>
    <body name="microwave" pos="0.25 3.0 0.9" euler="0 0 90"><include file="fixtures/microwave.xml"/></body>
    <body name="toaster" pos="0.3 2.15 0.9" euler="0 0 90"><include file="fixtures/toaster.xml"/></body>
    <body name="coffee_machine" pos="0.28 1.75 0.9" euler="0 0 90"><include file="fixtures/coffee_machine.xml"/></body>
    <body name="trashcan" pos="0.3 0.75 0" euler="0 0 0"><include file="fixtures/trashcan.xml"/></body>
    <body name="table" pos="3.2 1.6 0" euler="0 0 0"><include file="fixtures/table.xml"/></body>
    <body name="lamp" pos="4.65 0.35 0" euler="0 0 0"><include file="fixtures/lamp.xml"/></body>
    <body name="apple" pos="1.25 3.62 0.902" euler="0 0 0"><freejoint name="apple_joint"/><include file="objects/apple.xml"/></body>
    <body name="bread" pos="3.1 1.82 0.752" euler="0 0 0"><freejoint name="bread_joint"/><include file="objects/bread.xml"/></body>
    <body name="tomato" pos="3.45 1.45 0.752" euler="0 0 0"><freejoint name="tomato_joint"/><include file="objects/tomato.xml"/></body>
    <body name="potato" pos="3.15 1.45 0.752" euler="0 0 20"><freejoint name="potato_joint"/><include file="objects/potato.xml"/></body>
    <body name="lettuce" pos="2.85 1.45 0.752" euler="0 0 0"><freejoint name="lettuce_joint"/><include file="objects/lettuce.xml"/></body>
    <body name="spoon" pos="1.5 3.6 0.902" euler="0 0 90"><freejoint name="spoon_joint"/><include file="objects/spoon.xml"/></body>
    <body name="fork" pos="1.62 3.6 0.902" euler="0 0 90"><freejoint name="fork_joint"/><include file="objects/fork.xml"/></body>
    <body name="spatula" pos="1.38 3.6 0.902" euler="0 0 90"><freejoint name="spatula_joint"/><include file="objects/spatula.xml"/></body>
    <body name="knife" pos="0.3 1.33 0.902" euler="0 0 90"><freejoint name="knife_joint"/><include file="objects/knife.xml"/></body>
    <body name="butterknife" pos="0.3 2.48 0.902" euler="0 0 90"><freejoint name="butterknife_joint"/><include file="objects/butterknife.xml"/></body>
    <body name="plate" pos="2.67 3.62 0.902" euler="0 0 0"><freejoint name="plate_joint"/><include file="objects/plate.xml"/></body>
    <body name="pot" pos="2.25 3.55 0.917" euler="0 0 0"><freejoint name="pot_joint"/><include file="objects/pot.xml"/></body>
    <body name="pan" pos="1.9 3.55 0.917" euler="0 0 60"><freejoint name="pan_joint"/><include file="objects/pan.xml"/></body>
    <body name="salt_shaker" pos="3.65 1.86 0.752" euler="0 0 0"><freejoint name="salt_shaker_joint"/><include file="objects/salt_shaker.xml"/></body>
    <body name="pepper_shaker" pos="3.76 1.86 0.752" euler="0 0 0"><freejoint name="pepper_shaker_joint"/><include file="objects/pepper_shaker.xml"/></body>
    <body name="mug" pos="2.72 3.88 0.902" euler="0 0 0"><freejoint name="mug_joint"/><include file="objects/mug.xml"/></body>
    <body name="apple_sliced" pos="0.50 0.5 -1.998"><freejoint name="apple_sliced_joint"/><include file="objects/apple_sliced.xml"/></body>
    <body name="bread_sliced" pos="1.30 0.5 -1.998"><freejoint name="bread_sliced_joint"/><include file="objects/bread_sliced.xml"/></body>
    <body name="tomato_sliced" pos="2.10 0.5 -1.998"><freejoint name="tomato_sliced_joint"/><include file="objects/tomato_sliced.xml"/></body>
    <body name="potato_sliced" pos="2.90 0.5 -1.998"><freejoint name="potato_sliced_joint"/><include file="objects/potato_sliced.xml"/></body>
    <body name="lettuce_sliced" pos="3.70 0.5 -1.998"><freejoint name="lettuce_sliced_joint"/><include file="objects/lettuce_sliced.xml"/></body>
  </worldbody>
  <equality>
    <!-- grasps: activated by pickup with the relative pose taken from the current poses -->
    <weld name="grasp_apple" body1="hand" body2="apple" active="false" solref="0.01 1"/>
    <weld name="grasp_bread" body1="hand" body2="bread" active="false" solref="0.01 1"/>
    <weld name="grasp_tomato" body1="hand" body2="tomato" active="false" solref="0.01 1"/>
    <weld name="grasp_potato" body1="hand" body2="potato" active="false" solref="0.01 1"/>
    <weld name="grasp_lettuce" body1="hand" body2="lettuce" active="false" solref="0.01 1"/>
    <weld name="grasp_spoon" body1="hand" body2="spoon" active="false" solref="0.01 1"/>
    <weld name="grasp_fork" body1="hand" body2="fork" active="false" solref="0.01 1"/>
    <weld name="grasp_spatula" body1="hand" body2="spatula" active="false" solref="0.01 1"/>
    <weld name="grasp_knife" body1="hand" body2="knife" active="false" solref="0.01 1"/>
    <weld name="grasp_butterknife" body1="hand" body2="butterknife" active="false" solref="0.01 1"/>
    <weld name="grasp_plate" body1="hand" body2="plate" active="false" solref="0.01 1"/>
    <weld name="grasp_pot" body1="hand" body2="pot" active="false" solref="0.01 1"/>
    <weld name="grasp_pan" body1="hand" body2="pan" active="false" solref="0.01 1"/>
    <weld name="grasp_salt_shaker" body1="hand" body2="salt_shaker" active="false" solref="0.01 1"/>
    <weld name="grasp_pepper_shaker" body1="hand" body2="pepper_shaker" active="false" solref="0.01 1"/>
    <weld name="grasp_mug" body1="hand" body2="mug" active="false" solref="0.01 1"/>
    <weld name="grasp_apple_sliced" body1="hand" body2="apple_sliced" active="false" solref="0.01 1"/>
    <weld name="grasp_bread_sliced" body1="hand" body2="bread_sliced" active="false" solref="0.01 1"/>
    <weld name="grasp_tomato_sliced" body1="hand" body2="tomato_sliced" active="false" solref="0.01 1"/>
    <weld name="grasp_potato_sliced" body1="hand" body2="potato_sliced" active="false" solref="0.01 1"/>
    <weld name="grasp_lettuce_sliced" body1="hand" body2="lettuce_sliced" active="false" solref="0.01 1"/>
  </equality>
</mujoco>

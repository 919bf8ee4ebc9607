<mujoco>
  <compiler angle="degree" meshdir="../assets/meshes" texturedir="../assets/textures" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast">
    <!-- we end the episode ourselves on a physics warning (MuJoCo must never reset state silently);
         bodies at rest sleep, so settling after a place costs ~4 ms instead of ~19 -->
    <flag autoreset="disable" sleep="enable"/>
  </option>
  <size memory="16M"/>
  <statistic extent="4" center="2.5 2 1"/>
  <visual>
    <!-- shadows and multisampling cost 10-50x on llvmpipe at 84x84 -->
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="6" numquads="1"/>
    <global offwidth="640" offheight="480" fovy="60"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.005" zfar="10"/>
    <rgba haze="0.8 0.8 0.8 1"/>
  </visual>
</mujoco>

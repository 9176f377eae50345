<?xml version="1.0" ?>
<!-- Unitree A1, fixed trunk, inertial set '2022' (docs/a1-leg-model.md); written by assets/urdf/generate.py -->
<robot name="a1_2022">
  <link name="trunk">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0.0041 -0.0005"/>
      <mass value="6.0"/>
      <inertia ixx="0.0158533" ixy="-3.66e-05" ixz="-6.11e-05" iyy="0.0377999" iyz="-2.75e-05" izz="0.0456542"/>
    </inertial>
  </link>
  <joint name="FR_hip_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0.1805 -0.047 0"/>
    <parent link="trunk"/>
    <child link="FR_hip"/>
    <axis xyz="1 0 0"/>
    <limit effort="33.5" lower="-0.8028514559173915" upper="0.8028514559173915" velocity="21"/>
  </joint>
  <link name="FR_hip">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003875 -0.001622 4.2e-05"/>
      <mass value="0.595"/>
      <inertia ixx="0.000402747" ixy="8.709e-06" ixz="-2.97e-07" iyy="0.000691123" iyz="5.45e-07" izz="0.000487919"/>
    </inertial>
  </link>
  <joint name="FR_thigh_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 -0.0838 0"/>
    <parent link="FR_hip"/>
    <child link="FR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-1.0471975511965976" upper="4.1887902047863905" velocity="21"/>
  </joint>
  <link name="FR_thigh">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003574 0.019529 -0.030323"/>
      <mass value="0.888"/>
      <inertia ixx="0.005251806" ixy="2.168e-06" ixz="0.000346889" iyy="0.005000475" iyz="2.8174e-05" izz="0.0011102"/>
    </inertial>
  </link>
  <joint name="FR_calf_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="FR_thigh"/>
    <child link="FR_calf"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-2.6965336943312392" upper="-0.9162978572970231" velocity="21"/>
  </joint>
  <link name="FR_calf">
    <inertial>
      <origin rpy="0 0 0" xyz="0.007105 -0.000239 -0.096933"/>
      <mass value="0.151"/>
      <inertia ixx="0.002344758" ixy="0" ixz="-0.000141275" iyy="0.002360755" iyz="0" izz="3.1158e-05"/>
    </inertial>
  </link>
  <joint name="FR_foot_fixed" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="FR_calf"/>
    <child link="FR_foot"/>
  </joint>
  <link name="FR_foot">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="9.6e-06" ixy="0" ixz="0" iyy="9.6e-06" iyz="0" izz="9.6e-06"/>
    </inertial>
  </link>
  <joint name="FL_hip_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0.1805 0.047 0"/>
    <parent link="trunk"/>
    <child link="FL_hip"/>
    <axis xyz="1 0 0"/>
    <limit effort="33.5" lower="-0.8028514559173915" upper="0.8028514559173915" velocity="21"/>
  </joint>
  <link name="FL_hip">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003875 0.001622 4.2e-05"/>
      <mass value="0.595"/>
      <inertia ixx="0.000402747" ixy="-8.709e-06" ixz="-2.97e-07" iyy="0.000691123" iyz="-5.45e-07" izz="0.000487919"/>
    </inertial>
  </link>
  <joint name="FL_thigh_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0.0838 0"/>
    <parent link="FL_hip"/>
    <child link="FL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-1.0471975511965976" upper="4.1887902047863905" velocity="21"/>
  </joint>
  <link name="FL_thigh">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003574 -0.019529 -0.030323"/>
      <mass value="0.888"/>
      <inertia ixx="0.005251806" ixy="-2.168e-06" ixz="0.000346889" iyy="0.005000475" iyz="-2.8174e-05" izz="0.0011102"/>
    </inertial>
  </link>
  <joint name="FL_calf_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="FL_thigh"/>
    <child link="FL_calf"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-2.6965336943312392" upper="-0.9162978572970231" velocity="21"/>
  </joint>
  <link name="FL_calf">
    <inertial>
      <origin rpy="0 0 0" xyz="0.007105 0.000239 -0.096933"/>
      <mass value="0.151"/>
      <inertia ixx="0.002344758" ixy="0" ixz="-0.000141275" iyy="0.002360755" iyz="0" izz="3.1158e-05"/>
    </inertial>
  </link>
  <joint name="FL_foot_fixed" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="FL_calf"/>
    <child link="FL_foot"/>
  </joint>
  <link name="FL_foot">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="9.6e-06" ixy="0" ixz="0" iyy="9.6e-06" iyz="0" izz="9.6e-06"/>
    </inertial>
  </link>
  <joint name="RR_hip_joint" type="revolute">
    <origin rpy="0 0 0" xyz="-0.1805 -0.047 0"/>
    <parent link="trunk"/>
    <child link="RR_hip"/>
    <axis xyz="1 0 0"/>
    <limit effort="33.5" lower="-0.8028514559173915" upper="0.8028514559173915" velocity="21"/>
  </joint>
  <link name="RR_hip">
    <inertial>
      <origin rpy="0 0 0" xyz="0.003875 -0.001622 4.2e-05"/>
      <mass value="0.595"/>
      <inertia ixx="0.000402747" ixy="-8.709e-06" ixz="2.97e-07" iyy="0.000691123" iyz="5.45e-07" izz="0.000487919"/>
    </inertial>
  </link>
  <joint name="RR_thigh_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 -0.0838 0"/>
    <parent link="RR_hip"/>
    <child link="RR_thigh"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-1.0471975511965976" upper="4.1887902047863905" velocity="21"/>
  </joint>
  <link name="RR_thigh">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003574 0.019529 -0.030323"/>
      <mass value="0.888"/>
      <inertia ixx="0.005251806" ixy="2.168e-06" ixz="0.000346889" iyy="0.005000475" iyz="2.8174e-05" izz="0.0011102"/>
    </inertial>
  </link>
  <joint name="RR_calf_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="RR_thigh"/>
    <child link="RR_calf"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-2.6965336943312392" upper="-0.9162978572970231" velocity="21"/>
  </joint>
  <link name="RR_calf">
    <inertial>
      <origin rpy="0 0 0" xyz="0.007105 -0.000239 -0.096933"/>
      <mass value="0.151"/>
      <inertia ixx="0.002344758" ixy="0" ixz="-0.000141275" iyy="0.002360755" iyz="0" izz="3.1158e-05"/>
    </inertial>
  </link>
  <joint name="RR_foot_fixed" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="RR_calf"/>
    <child link="RR_foot"/>
  </joint>
  <link name="RR_foot">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="9.6e-06" ixy="0" ixz="0" iyy="9.6e-06" iyz="0" izz="9.6e-06"/>
    </inertial>
  </link>
  <joint name="RL_hip_joint" type="revolute">
    <origin rpy="0 0 0" xyz="-0.1805 0.047 0"/>
    <parent link="trunk"/>
    <child link="RL_hip"/>
    <axis xyz="1 0 0"/>
    <limit effort="33.5" lower="-0.8028514559173915" upper="0.8028514559173915" velocity="21"/>
  </joint>
  <link name="RL_hip">
    <inertial>
      <origin rpy="0 0 0" xyz="0.003875 0.001622 4.2e-05"/>
      <mass value="0.595"/>
      <inertia ixx="0.000402747" ixy="8.709e-06" ixz="2.97e-07" iyy="0.000691123" iyz="-5.45e-07" izz="0.000487919"/>
    </inertial>
  </link>
  <joint name="RL_thigh_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0.0838 0"/>
    <parent link="RL_hip"/>
    <child link="RL_thigh"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-1.0471975511965976" upper="4.1887902047863905" velocity="21"/>
  </joint>
  <link name="RL_thigh">
    <inertial>
      <origin rpy="0 0 0" xyz="-0.003574 -0.019529 -0.030323"/>
      <mass value="0.888"/>
      <inertia ixx="0.005251806" ixy="-2.168e-06" ixz="0.000346889" iyy="0.005000475" iyz="-2.8174e-05" izz="0.0011102"/>
    </inertial>
  </link>
  <joint name="RL_calf_joint" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="RL_thigh"/>
    <child link="RL_calf"/>
    <axis xyz="0 1 0"/>
    <limit effort="33.5" lower="-2.6965336943312392" upper="-0.9162978572970231" velocity="21"/>
  </joint>
  <link name="RL_calf">
    <inertial>
      <origin rpy="0 0 0" xyz="0.007105 0.000239 -0.096933"/>
      <mass value="0.151"/>
      <inertia ixx="0.002344758" ixy="0" ixz="-0.000141275" iyy="0.002360755" iyz="0" izz="3.1158e-05"/>
    </inertial>
  </link>
  <joint name="RL_foot_fixed" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 -0.2"/>
    <parent link="RL_calf"/>
    <child link="RL_foot"/>
  </joint>
  <link name="RL_foot">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.06"/>
      <inertia ixx="9.6e-06" ixy="0" ixz="0" iyy="9.6e-06" iyz="0" izz="9.6e-06"/>
    </inertial>
  </link>
</robot>

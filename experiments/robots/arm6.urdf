<?xml version="1.0"?>
<!-- A 6-DOF industrial-style arm (UR5-class: 0.85 m reach, 5 kg payload class) for the
     experiments: shoulder pan/lift, elbow, three wrist joints, all revolute, upright at q = 0
     (z up). Links are uniform solid cylinders of plausible masses (17 kg moving in all), so
     their inertia tensors are diagonal in each link frame; the effort limits are those of
     UR5-class gearmotors. The DC motors driving the joints are not part of a URDF: they are given
     in the experiment's configuration. -->
<robot name="arm6">
  <link name="world"/>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0072" ixy="0" ixz="0" iyy="0.0072" iyz="0" izz="0.0072"/>
    </inertial>
  </link>
  <joint name="shoulder_pan" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="150"/>
  </joint>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.0102675" ixy="0" ixz="0" iyy="0.00666" iyz="0" izz="0.0102675"/>
    </inertial>
  </link>
  <joint name="shoulder_lift" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.136 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="150"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <mass value="8.4"/>
      <inertia ixx="0.133997" ixy="0" ixz="0" iyy="0.133997" iyz="0" izz="0.01512"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.12 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="150"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0 0 0.196" rpy="0 0 0"/>
      <mass value="2.3"/>
      <inertia ixx="0.0303723" ixy="0" ixz="0" iyy="0.0303723" iyz="0" izz="0.00184"/>
    </inertial>
  </link>
  <joint name="wrist_1" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.392" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="28"/>
  </joint>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0.09 0" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00192" ixy="0" ixz="0" iyy="0.00096" iyz="0" izz="0.00192"/>
    </inertial>
  </link>
  <joint name="wrist_2" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="28"/>
  </joint>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00192" ixy="0" ixz="0" iyy="0.00192" iyz="0" izz="0.00096"/>
    </inertial>
  </link>
  <joint name="wrist_3" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.095" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.15" effort="28"/>
  </joint>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0.07 0" rpy="0 0 0"/>
      <mass value="0.19"/>
      <inertia ixx="7.24375e-05" ixy="0" ixz="0" iyy="0.000116375" iyz="0" izz="7.24375e-05"/>
    </inertial>
  </link>
  <joint name="flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0.082 0" rpy="-1.5708 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>

<?xml version="1.0"?>
<!-- Test robot: 3-DOF arm with a two-finger gripper (a tree: two prismatic fingers on the palm)
     and a camera fixed to the palm. Pick one chain with tip=; the other finger is locked. -->
<robot name="gripper_arm">
  <link name="world"/>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0108802" ixy="0.000876894" ixz="0.00091748" iyy="0.00670156" iyz="0.000184731" izz="0.00671828"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper"/>
    <origin xyz="0 0 0.08" rpy="0 0 0.4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="2" effort="80"/>
  </joint>
  <link name="upper">
    <inertial>
      <origin xyz="0 0.01 0.12" rpy="0.2 0.1 0"/>
      <mass value="1.6"/>
      <inertia ixx="0.00945208" ixy="-0.00125644" ixz="-0.000411444" iyy="0.00231014" iyz="-0.00240903" izz="0.00887779"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="fore"/>
    <origin xyz="0 0.03 0.25" rpy="1.5708 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" velocity="2" effort="60"/>
  </joint>
  <link name="fore">
    <inertial>
      <origin xyz="0.11 0 -0.02" rpy="0 0.4 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.00265978" ixy="-0.000250386" ixz="-0.00227405" iyy="0.00498326" iyz="-0.000258918" izz="0.00297363"/>
    </inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="fore"/>
    <child link="palm"/>
    <origin xyz="0.22 0 0" rpy="-0.3 0.5 0.1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="3" effort="20"/>
  </joint>
  <link name="palm">
    <inertial>
      <origin xyz="0.03 0 0" rpy="0.1 0 0.3"/>
      <mass value="0.4"/>
      <inertia ixx="0.000329678" ixy="1.60784e-05" ixz="1.5031e-05" iyy="0.000241978" iyz="-1.70879e-05" izz="0.00015501"/>
    </inertial>
  </link>
  <joint name="camera_mount" type="fixed">
    <parent link="palm"/>
    <child link="camera"/>
    <origin xyz="0 0.05 0.03" rpy="0 -0.6 0"/>
  </joint>
  <link name="camera">
    <inertial>
      <origin xyz="0 0 0.01" rpy="0.3 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="3.74078e-05" ixy="-2.21167e-05" ixz="-2.5106e-05" iyy="0.000105986" iyz="-7.3944e-06" izz="0.000104106"/>
    </inertial>
  </link>
  <joint name="finger_left_joint" type="prismatic">
    <parent link="palm"/>
    <child link="finger_left"/>
    <origin xyz="0.06 0.02 0" rpy="0 0 0.1"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" velocity="0.1" effort="30"/>
  </joint>
  <link name="finger_left">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 0.2 0"/>
      <mass value="0.05"/>
      <inertia ixx="5.8941e-06" ixy="1.94536e-06" ixz="1.93585e-06" iyy="5.35239e-06" iyz="-2.04752e-06" izz="4.79518e-06"/>
    </inertial>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="palm"/>
    <child link="finger_right"/>
    <origin xyz="0.06 -0.02 0" rpy="0 0 -0.1"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.04" velocity="0.1" effort="30"/>
  </joint>
  <link name="finger_right">
    <inertial>
      <origin xyz="0.02 0 0" rpy="0 -0.2 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.7842e-06" ixy="-1.10615e-06" ixz="1.02787e-06" iyy="7.13664e-06" iyz="4.7402e-07" izz="7.12083e-06"/>
    </inertial>
  </link>
</robot>

<?xml version="1.0"?>
<!-- Test robot: 6-DOF spatial arm R-R-P-(fixed)-R(continuous)-R-R with full inertia tensors,
     rpy offsets on joint and inertial origins, non-unit and oblique axes and fixed links with mass.
     Geometry and inertias are arbitrary (physically valid); written for the Pinocchio comparison. -->
<robot name="spatial_arm6">
  <link name="world"/>
  <joint name="world_to_base" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0.3"/>
  </joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0195808" ixy="0.00314573" ixz="0.00438824" iyy="0.0178719" iyz="0.0033553" izz="0.0201473"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.01 -0.02 0.1" rpy="0.1 -0.05 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" velocity="2.0" effort="150"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.02 0.01 0.08" rpy="0.3 -0.2 0.5"/>
      <mass value="2.5"/>
      <inertia ixx="0.0103995" ixy="0.00089728" ixz="9.90781e-05" iyy="0.00556198" iyz="0.00139274" izz="0.0108718"/>
    </inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.03 0.05 0.16" rpy="1.2 0.3 -0.4"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" velocity="2.0" effort="150"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.15 -0.01 0.02" rpy="-0.4 0.7 0.1"/>
      <mass value="1.8"/>
      <inertia ixx="0.0189108" ixy="-0.00266668" ixz="-0.00031108" iyy="0.00257234" iyz="-0.00195544" izz="0.0191069"/>
    </inertial>
  </link>
  <joint name="j3" type="prismatic">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.3 0.02 -0.01" rpy="-0.3 0.2 0.9"/>
    <axis xyz="0.3 0.1 0.95"/>
    <limit lower="-0.05" upper="0.2" velocity="0.5" effort="400"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.01 0.02 0.1" rpy="0.2 0.1 -0.6"/>
      <mass value="1.1"/>
      <inertia ixx="0.00595171" ixy="-0.000184776" ixz="-0.00105571" iyy="0.00594886" iyz="-0.000754168" izz="0.00111609"/>
    </inertial>
  </link>
  <joint name="j3_flange" type="fixed">
    <parent link="link3"/>
    <child link="flange"/>
    <origin xyz="0 0.01 0.22" rpy="0.5 -0.8 0.25"/>
  </joint>
  <link name="flange">
    <inertial>
      <origin xyz="0.01 -0.02 0.015" rpy="1 0.2 -0.3"/>
      <mass value="0.45"/>
      <inertia ixx="0.000579316" ixy="7.58753e-05" ixz="-3.25313e-05" iyy="0.000361308" iyz="-1.02074e-05" izz="0.000341876"/>
    </inertial>
  </link>
  <joint name="j4" type="continuous">
    <parent link="flange"/>
    <child link="link4"/>
    <origin xyz="0.02 0 0.03" rpy="0 1.1 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0" velocity="3.0" effort="40"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.08 0.01 -0.01" rpy="0.1 -0.3 0.2"/>
      <mass value="0.9"/>
      <inertia ixx="0.00115896" ixy="-0.000785652" ixz="-0.000645143" iyy="0.0022729" iyz="-0.000376915" izz="0.00234314"/>
    </inertial>
  </link>
  <joint name="j5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0.17 -0.02 0.01" rpy="-0.7 0 0.35"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="-2.5" upper="2.5" velocity="3.0" effort="40"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0 0.04 0.03" rpy="0.6 0.4 -0.2"/>
      <mass value="0.6"/>
      <inertia ixx="0.000407991" ixy="7.85694e-06" ixz="-0.000164332" iyy="0.000630269" iyz="2.58315e-05" izz="0.00057174"/>
    </inertial>
  </link>
  <joint name="j6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.01 0.09 0.02" rpy="0.2 -0.4 1.3"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3.1" upper="3.1" velocity="4.0" effort="20"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0.3 0.9"/>
      <mass value="0.25"/>
      <inertia ixx="8.54169e-05" ixy="5.93875e-08" ixz="2.86133e-08" iyy="0.000100634" iyz="7.33178e-06" izz="8.89492e-05"/>
    </inertial>
  </link>
  <joint name="tool_mount" type="fixed">
    <parent link="link6"/>
    <child link="tool"/>
    <origin xyz="0 0.01 0.04" rpy="0.3 0 -0.5"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0.01 0 0.05" rpy="-0.2 0.5 0.1"/>
      <mass value="0.35"/>
      <inertia ixx="0.000243336" ixy="4.27902e-06" ixz="-0.000109935" iyy="0.000361873" iyz="-7.15822e-06" izz="0.000217291"/>
    </inertial>
  </link>
  <joint name="tcp_frame" type="fixed">
    <parent link="tool"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>
</robot>

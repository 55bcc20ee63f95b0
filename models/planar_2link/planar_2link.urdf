<?xml version="1.0"?>
<!--
  Two-link arm in the vertical x-z plane (both axes along base +y), for fast unit tests.
  Link 1: 0.5 m, 5 kg rod; link 2: 0.4 m, 3 kg rod with a 1 kg tip mass. At q = 0 both links
  point along base +x (horizontal), so gravity loads both joints.
-->
<robot name="planar_2link">
  <link name="base_link"/>
  <link name="link_1">
    <inertial>
      <origin xyz="0.25 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0025" iyy="0.1054" izz="0.1054" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.03" length="0.5"/></geometry>
    </visual>
  </link>
  <link name="link_2">
    <inertial>
      <origin xyz="0.25 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0015" iyy="0.0700" izz="0.0700" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.025" length="0.4"/></geometry>
    </visual>
  </link>
  <link name="tool0"/>
  <link name="tcp"/>
  <joint name="base_weld" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="0" velocity="5"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0.5 0 0"/>
    <parent link="link_1"/>
    <child link="link_2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="0" velocity="5"/>
  </joint>
  <joint name="flange" type="fixed">
    <origin xyz="0.4 0 0"/>
    <parent link="link_2"/>
    <child link="tool0"/>
  </joint>
  <joint name="tool" type="fixed">
    <parent link="tool0"/>
    <child link="tcp"/>
  </joint>
</robot>

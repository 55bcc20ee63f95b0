<?xml version="1.0"?>
<!--
  One link on a vertical axis (gravity along the axis, so no gravity torque): the two-mass
  resonance test model. The link is a uniform 10 kg rod of 0.6 m along +x with its near end on
  the axis: J_l = m L^2 / 3 = 1.2 kg m^2 about the joint axis (the rod's transverse radius is
  neglected: ixx = 0).
-->
<robot name="single_joint">
  <link name="base_link"/>
  <link name="link_1">
    <inertial>
      <origin xyz="0.3 0 0"/>
      <mass value="10"/>
      <inertia ixx="0" iyy="0.3" izz="0.3" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.3 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.6"/></geometry>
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
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="0" velocity="5"/>
  </joint>
  <joint name="flange" type="fixed">
    <origin xyz="0.6 0 0"/>
    <parent link="link_1"/>
    <child link="tool0"/>
  </joint>
  <joint name="tool" type="fixed">
    <parent link="tool0"/>
    <child link="tcp"/>
  </joint>
</robot>

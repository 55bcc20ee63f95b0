<?xml version="1.0"?>
<!--
  FANUC M-16iB/20, rigid (load-side) description.

  Kinematics: the public ROS-Industrial fanuc_m16ib_support joint origins (J1 z 0.525 from the
  base plate, J2 x 0.150, J3 z 0.770, J4 z 0.100, J5 x 0.740, J6 x 0.100; the +/-0.18759 m
  lateral offsets of J2/J3 cancel and are omitted) and joint axes (z, y, -y, -x, -y, -x).
  At q = 0 the upper arm is vertical and the forearm and tool point along base +x.
  Joint limits from the FANUC data sheet: J1 +/-170, J2 -90/+160, J3 -170/+290, J4 +/-200,
  J5 +/-140, J6 +/-450 deg.

  Inertial data are not public. They are estimated (see models/fanuc_m16ib20/README.md):
  each link is a uniform solid (box or cylinder) of the link's outer size, with masses split
  from the data-sheet total of about 220 kg (base 60 kg fixed, turret 60, upper arm 40,
  J3 housing with the wrist motors 35, forearm 15, wrist 4) and an end effector of 6 kg
  (flange, tool and the accelerometer) lumped into link_6.
-->
<robot name="fanuc_m16ib20">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.12"/>
      <mass value="60"/>
      <inertia ixx="1.2" iyy="1.2" izz="1.6" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.12"/>
      <geometry><cylinder radius="0.25" length="0.245"/></geometry>
    </visual>
  </link>
  <!-- Turret: box 0.40 x 0.40 x 0.40 m, 60 kg, centre 0.05 m forward and 0.08 m below J2. -->
  <link name="link_1">
    <inertial>
      <origin xyz="0.05 0 -0.08"/>
      <mass value="60"/>
      <inertia ixx="1.6" iyy="1.6" izz="1.6" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.05 0 -0.08"/>
      <geometry><box size="0.40 0.40 0.40"/></geometry>
    </visual>
  </link>
  <!-- Upper arm: cylinder r 0.10 m, length 0.77 m along z, 40 kg. -->
  <link name="link_2">
    <inertial>
      <origin xyz="0 0 0.385"/>
      <mass value="40"/>
      <inertia ixx="2.076" iyy="2.076" izz="0.2" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.385"/>
      <geometry><cylinder radius="0.10" length="0.77"/></geometry>
    </visual>
  </link>
  <!-- J3 housing with the J4-J6 motors: box 0.35 m, 35 kg, behind and above J3. -->
  <link name="link_3">
    <inertial>
      <origin xyz="-0.02 0 0.08"/>
      <mass value="35"/>
      <inertia ixx="0.715" iyy="0.715" izz="0.715" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="-0.02 0 0.08"/>
      <geometry><box size="0.35 0.35 0.35"/></geometry>
    </visual>
  </link>
  <!-- Forearm: cylinder r 0.07 m, length 0.74 m along x, 15 kg. -->
  <link name="link_4">
    <inertial>
      <origin xyz="0.37 0 0"/>
      <mass value="15"/>
      <inertia ixx="0.0368" iyy="0.703" izz="0.703" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.37 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.07" length="0.74"/></geometry>
    </visual>
  </link>
  <!-- Wrist: box 0.12 m, 4 kg, centred 0.03 m past J5. -->
  <link name="link_5">
    <inertial>
      <origin xyz="0.03 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0096" iyy="0.0096" izz="0.0096" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 0"/>
      <geometry><box size="0.12 0.12 0.12"/></geometry>
    </visual>
  </link>
  <!-- Flange + end effector + accelerometer: box 0.16 x 0.15 x 0.15 m, 6 kg. -->
  <link name="link_6">
    <inertial>
      <origin xyz="0.08 0 0"/>
      <mass value="6"/>
      <inertia ixx="0.0225" iyy="0.0241" izz="0.0241" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.08 0 0"/>
      <geometry><box size="0.16 0.15 0.15"/></geometry>
    </visual>
  </link>
  <link name="tool0"/>
  <!-- Tool centre point: 0.20 m beyond the flange along the tool axis (link_6 +x). -->
  <link name="tcp"/>

  <joint name="base_weld" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <origin xyz="0 0 0.525"/>
    <parent link="base_link"/>
    <child link="link_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="0" velocity="2.8798"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0.15 0 0"/>
    <parent link="link_1"/>
    <child link="link_2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="2.7925" effort="0" velocity="2.8798"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <origin xyz="0 0 0.77"/>
    <parent link="link_2"/>
    <child link="link_3"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.9671" upper="5.0615" effort="0" velocity="3.0543"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <origin xyz="0 0 0.1"/>
    <parent link="link_3"/>
    <child link="link_4"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3.4907" upper="3.4907" effort="0" velocity="6.1087"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <origin xyz="0.74 0 0"/>
    <parent link="link_4"/>
    <child link="link_5"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.4435" upper="2.4435" effort="0" velocity="5.9341"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <origin xyz="0.1 0 0"/>
    <parent link="link_5"/>
    <child link="link_6"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-7.8540" upper="7.8540" effort="0" velocity="9.0757"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="link_6"/>
    <child link="tool0"/>
  </joint>
  <joint name="tool" type="fixed">
    <origin xyz="0.2 0 0"/>
    <parent link="tool0"/>
    <child link="tcp"/>
  </joint>
</robot>

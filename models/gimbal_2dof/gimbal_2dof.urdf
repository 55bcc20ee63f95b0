<?xml version="1.0"?>
<!--
  Two-DOF gimbal: the Quanser 3-DOF gyroscope of Wang, Chen & Tomizuka (2013, §4, Fig. 2b)
  with its outer rectangular gimbal fixed (size 0.7 x 0.5 x 0.5 m).

  joint_1: outer (fixed) frame -> red gimbal, axis base +x (horizontal), at the centre 0.35 m
           above the base plate.
  joint_2: red gimbal -> blue gimbal, axis +z of the red gimbal: perpendicular to joint_1 and
           vertical at q = 0 (so the accelerometer cannot see joint_2 while joint_1 is near 0,
           the hard case of §3).
  Masses/inertias are rough (aluminium rings, the blue gimbal carries the rotor disk); the
  experiment prescribes the motion, so they only size the actuator effort.
  The actuators (transmissions) let an inverse-dynamics controller move the gimbals "by hand".
-->
<robot name="gimbal_2dof">
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.25"/>
      <geometry><box size="0.7 0.05 0.5"/></geometry>
    </visual>
  </link>
  <!-- Red gimbal: ring 0.45 x 0.45 m, 1.2 kg. -->
  <link name="red_gimbal">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.04" iyy="0.04" izz="0.06" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <geometry><box size="0.45 0.03 0.45"/></geometry>
    </visual>
  </link>
  <!-- Blue gimbal with the rotor disk: 1.8 kg. -->
  <link name="blue_gimbal">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.03" iyy="0.03" izz="0.04" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.15" length="0.03"/></geometry>
    </visual>
  </link>
  <joint name="base_weld" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <origin xyz="0 0 0.35"/>
    <parent link="base_link"/>
    <child link="red_gimbal"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="50" velocity="6"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="red_gimbal"/>
    <child link="blue_gimbal"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="50" velocity="6"/>
  </joint>
  <transmission name="joint_1_tx">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint_1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint_1_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint_2_tx">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint_2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="joint_2_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
</robot>

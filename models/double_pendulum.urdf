<?xml version="1.0"?>
<!--
  Double pendulum for gnms: two uniform 0.5 m rods of 1 kg hanging from a fixed base, both joints
  about y. Our own plausible numbers. Frame `tip` at the end of the second rod.
-->
<robot name="double_pendulum">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" effort="20.0" velocity="10.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020933333333333" ixy="0" ixz="0" iyy="0.020933333333333" iyz="0" izz="0.0002"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" effort="20.0" velocity="10.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020933333333333" ixy="0" ixz="0" iyy="0.020933333333333" iyz="0" izz="0.0002"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>

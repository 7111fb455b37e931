<?xml version="1.0"?>
<!--
  arm6: a 6-DoF fixed-base arm for gnms, the kind of manipulator the paper's arm examples use.
  Kinematics (joint placements and axes), joint limits and link masses are the published UR5 numbers
  of Universal Robots' ur_description. Centres of mass and inertia tensors are our own: solid cylinders
  along each link, with small offsets and tilted principal axes so that every tensor is full (one
  inertial, the forearm's, is given with its own rpy instead). Tool frame `tool0` on a fixed joint.
  Axes are z, y, y, y, z, y: unlike HyQ, most joints do not rotate about local z.
-->
<robot name="arm6">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.007758333333333" ixy="0" ixz="0" iyy="0.007758333333333" iyz="0" izz="0.01125"/>
    </inertial>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" effort="150.0" velocity="3.15"/>
  </joint>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0.02 -0.005" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.010264262331589" ixy="0.000107889901754" ixz="5.401425459e-06" iyy="0.006672248905291" iyz="-0.000179993497818" izz="0.01025848876312"/>
    </inertial>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.57079632679 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" effort="150.0" velocity="3.15"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0.004 -0.01 0.2125" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.132357437918781" ixy="-7.6624778791e-05" ixz="0.003344950388282" iyy="0.13238763130761" iyz="0.002750227635573" izz="0.012393189606942"/>
    </inertial>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" effort="150.0" velocity="3.15"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.003 0.005 0.196" rpy="0.01 0.02 -0.05"/>
      <mass value="2.275"/>
      <inertia ixx="0.030042133333333" ixy="0" ixz="0" iyy="0.030042133333333" iyz="0" izz="0.00182"/>
    </inertial>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.57079632679 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" effort="28.0" velocity="3.2"/>
  </joint>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0.001 0.05 0.002" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.001902449958143" ixy="2.0449365818e-05" ixz="0" iyy="0.000880527041857" iyz="0" izz="0.001902859"/>
    </inertial>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" effort="28.0" velocity="3.2"/>
  </joint>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0.002 -0.001 0.05" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.001902856701439" ixy="4.5932895e-08" ixz="1.532552449e-06" iyy="0.001901941107767" iyz="-3.062550218e-05" izz="0.000881038190793"/>
    </inertial>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.28318530718" upper="6.28318530718" effort="28.0" velocity="3.2"/>
  </joint>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0.06 0.001" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="8.8837327827e-05" ixy="-1.3388029475e-05" ixz="0" iyy="0.000127975784673" iyz="0" izz="8.4695925e-05"/>
    </inertial>
  </link>
  <joint name="tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="-1.57079632679 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>

<?xml version="1.0"?>
<!--
  Cart-pole for gnms: a cart on a prismatic joint along x (rail fixed to the world) and a pole on a
  revolute joint about y at the cart's origin. Our own plausible numbers: cart 1 kg, pole 0.1 kg as a
  uniform 1 m rod (centre of mass 0.5 m up the pole, upright at zero angle). Frame `tip` at the pole's end.
-->
<robot name="cartpole">
  <link name="rail">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="10.417166666666667" iyz="0" izz="10.417166666666667"/>
    </inertial>
  </link>
  <joint name="cart_joint" type="prismatic">
    <parent link="rail"/>
    <child link="cart"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.5" upper="2.5" effort="50.0" velocity="5.0"/>
  </joint>
  <link name="cart">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="pole_joint" type="continuous">
    <parent link="cart"/>
    <child link="pole"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <link name="pole">
    <inertial>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.008335833333333" ixy="0" ixz="0" iyy="0.008335833333333" iyz="0" izz="5e-06"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="pole"/>
    <child link="tip"/>
    <origin xyz="0 0 1" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>

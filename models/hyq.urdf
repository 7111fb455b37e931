<?xml version="1.0"?>
<!--
  HyQ (IIT's hydraulic quadruped) for gnms: a trunk and four legs of three revolute joints (HAA, HFE,
  KFE), each rotating about its own local z axis, and a frame <leg>_foot fixed to each lower leg.
  No meshes, no Gazebo or sensor elements.

  Written for this project from the published numbers of the BSD-3 description `hyq_no_sensors.urdf`
  in the PyPI package example-robot-data 6.0.0 (joint placements, axes, limits, damping, inertials).
  Where the upstream file hangs massive links on fixed joints (the IMU on the trunk, the 1e-6 kg
  dummies at the root and at the feet), their inertials are composed here into the moving body they
  are welded to, so that this file has exactly the upstream dynamics with 13 bodies and 4 frames:
  tools/reference/pinocchio_fixtures.py checks that Pinocchio gives the same mass matrix, RNEA, ABA
  and foot kinematics for both files. Numbers are written with all the digits of the composition.

  Joint order in Pinocchio (depth first, siblings by name): lf, lh, rf, rh legs; HAA, HFE, KFE each.
-->
<robot name="hyq">
  <!-- Trunk: 60.96 kg body, the 0.018 kg IMU and the 1e-6 kg dummy root link of the upstream
       description composed into one inertial about the trunk frame. -->
  <link name="trunk">
    <inertial>
      <origin xyz="0.056069132210483576 0.021493682615145088 0.003608114100034207" rpy="0 0 0"/>
      <mass value="60.978001"/>
      <inertia ixx="1.5727661697612334" ixy="0.02846618600478618" ixz="-0.20353938133009428" iyy="8.5027440336787" iyz="-0.0044243239198457854" izz="9.196487346534784"/>
    </inertial>
  </link>

  <!-- LF leg -->
  <joint name="lf_haa_joint" type="revolute">
    <parent link="trunk"/>
    <child link="lf_hipassembly"/>
    <origin xyz="0.3735 0.207 0" rpy="0 1.57079632679 3.14159265359"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.436332312999" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lf_hipassembly">
    <inertial>
      <origin xyz="0.04263 0 0.16931" rpy="0 0 0"/>
      <mass value="2.93"/>
      <inertia ixx="0.05071" ixy="-4e-05" ixz="-0.00159" iyy="0.05486" iyz="-5e-05" izz="0.00571"/>
    </inertial>
  </link>
  <joint name="lf_hfe_joint" type="revolute">
    <parent link="lf_hipassembly"/>
    <child link="lf_upperleg"/>
    <origin xyz="0.08 0 0" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.872664625997" upper="1.2217304764" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lf_upperleg">
    <inertial>
      <origin xyz="0.15074 -0.02625 0" rpy="0 0 0"/>
      <mass value="2.638"/>
      <inertia ixx="0.00368" ixy="-0.00302" ixz="0.0001" iyy="0.02719" iyz="2e-05" izz="0.02811"/>
    </inertial>
  </link>
  <joint name="lf_kfe_joint" type="revolute">
    <parent link="lf_upperleg"/>
    <child link="lf_lowerleg"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.44346095279" upper="-0.349065850399" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lf_lowerleg">
    <!-- lower leg (0.881 kg) with the 1e-6 kg dummy foot inertial of the upstream description -->
    <inertial>
      <origin xyz="0.12540025039699162 3.999995459710034e-05 -9.999988649275086e-05" rpy="0 0 0"/>
      <mass value="0.881001"/>
      <inertia ixx="0.0004710000000115804" ixy="6.1000008823985087e-05" ixz="-1.1000022059970065e-05" iyy="0.012561048664314772" iyz="-9.999999960097976e-07" izz="0.012331048664306373"/>
    </inertial>
  </link>
  <joint name="lf_foot_joint" type="fixed">
    <parent link="lf_lowerleg"/>
    <child link="lf_foot"/>
    <origin xyz="0.346 0 0" rpy="1.57079632679 0 -1.57079632679"/>
  </joint>
  <link name="lf_foot"/>

  <!-- RF leg -->
  <joint name="rf_haa_joint" type="revolute">
    <parent link="trunk"/>
    <child link="rf_hipassembly"/>
    <origin xyz="0.3735 -0.207 0" rpy="0 1.57079632679 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.436332312999" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rf_hipassembly">
    <inertial>
      <origin xyz="0.04263 0 -0.16931" rpy="0 0 0"/>
      <mass value="2.93"/>
      <inertia ixx="0.05071" ixy="4e-05" ixz="0.00159" iyy="0.05486" iyz="-5e-05" izz="0.00571"/>
    </inertial>
  </link>
  <joint name="rf_hfe_joint" type="revolute">
    <parent link="rf_hipassembly"/>
    <child link="rf_upperleg"/>
    <origin xyz="0.08 0 0" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.872664625997" upper="1.2217304764" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rf_upperleg">
    <inertial>
      <origin xyz="0.15074 -0.02625 0" rpy="0 0 0"/>
      <mass value="2.638"/>
      <inertia ixx="0.00368" ixy="-0.00302" ixz="0.0001" iyy="0.02719" iyz="2e-05" izz="0.02811"/>
    </inertial>
  </link>
  <joint name="rf_kfe_joint" type="revolute">
    <parent link="rf_upperleg"/>
    <child link="rf_lowerleg"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.44346095279" upper="-0.349065850399" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rf_lowerleg">
    <!-- lower leg (0.881 kg) with the 1e-6 kg dummy foot inertial of the upstream description -->
    <inertial>
      <origin xyz="0.12540025039699162 3.999995459710034e-05 -9.999988649275086e-05" rpy="0 0 0"/>
      <mass value="0.881001"/>
      <inertia ixx="0.0004710000000115804" ixy="6.1000008823985087e-05" ixz="-1.1000022059970065e-05" iyy="0.012561048664314772" iyz="-9.999999960097976e-07" izz="0.012331048664306373"/>
    </inertial>
  </link>
  <joint name="rf_foot_joint" type="fixed">
    <parent link="rf_lowerleg"/>
    <child link="rf_foot"/>
    <origin xyz="0.346 0 0" rpy="1.57079632679 0 -1.57079632679"/>
  </joint>
  <link name="rf_foot"/>

  <!-- LH leg -->
  <joint name="lh_haa_joint" type="revolute">
    <parent link="trunk"/>
    <child link="lh_hipassembly"/>
    <origin xyz="-0.3735 0.207 0" rpy="0 1.57079632679 3.14159265359"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.436332312999" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lh_hipassembly">
    <inertial>
      <origin xyz="0.04263 0 -0.16931" rpy="0 0 0"/>
      <mass value="2.93"/>
      <inertia ixx="0.05071" ixy="4e-05" ixz="0.00159" iyy="0.05486" iyz="-5e-05" izz="0.00571"/>
    </inertial>
  </link>
  <joint name="lh_hfe_joint" type="revolute">
    <parent link="lh_hipassembly"/>
    <child link="lh_upperleg"/>
    <origin xyz="0.08 0 0" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.872664625997" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lh_upperleg">
    <inertial>
      <origin xyz="0.15074 0.02625 0" rpy="0 0 0"/>
      <mass value="2.638"/>
      <inertia ixx="0.00368" ixy="0.00302" ixz="-0.0001" iyy="0.02719" iyz="2e-05" izz="0.02811"/>
    </inertial>
  </link>
  <joint name="lh_kfe_joint" type="revolute">
    <parent link="lh_upperleg"/>
    <child link="lh_lowerleg"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.349065850399" upper="2.44346095279" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="lh_lowerleg">
    <!-- lower leg (0.881 kg) with the 1e-6 kg dummy foot inertial of the upstream description -->
    <inertial>
      <origin xyz="0.12540025039699162 -3.999995459710034e-05 9.999988649275086e-05" rpy="0 0 0"/>
      <mass value="0.881001"/>
      <inertia ixx="0.0004710000000115804" ixy="-5.9000008823994884e-05" ixz="9.000022059979859e-06" iyy="0.012561048664314772" iyz="-9.999999960097976e-07" izz="0.012331048664306373"/>
    </inertial>
  </link>
  <joint name="lh_foot_joint" type="fixed">
    <parent link="lh_lowerleg"/>
    <child link="lh_foot"/>
    <origin xyz="0.346 0 0" rpy="1.57079632679 0 -1.57079632679"/>
  </joint>
  <link name="lh_foot"/>

  <!-- RH leg -->
  <joint name="rh_haa_joint" type="revolute">
    <parent link="trunk"/>
    <child link="rh_hipassembly"/>
    <origin xyz="-0.3735 -0.207 0" rpy="0 1.57079632679 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.436332312999" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rh_hipassembly">
    <inertial>
      <origin xyz="0.04263 0 0.16931" rpy="0 0 0"/>
      <mass value="2.93"/>
      <inertia ixx="0.05071" ixy="-4e-05" ixz="-0.00159" iyy="0.05486" iyz="-5e-05" izz="0.00571"/>
    </inertial>
  </link>
  <joint name="rh_hfe_joint" type="revolute">
    <parent link="rh_hipassembly"/>
    <child link="rh_upperleg"/>
    <origin xyz="0.08 0 0" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2217304764" upper="0.872664625997" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rh_upperleg">
    <inertial>
      <origin xyz="0.15074 0.02625 0" rpy="0 0 0"/>
      <mass value="2.638"/>
      <inertia ixx="0.00368" ixy="0.00302" ixz="-0.0001" iyy="0.02719" iyz="2e-05" izz="0.02811"/>
    </inertial>
  </link>
  <joint name="rh_kfe_joint" type="revolute">
    <parent link="rh_upperleg"/>
    <child link="rh_lowerleg"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.349065850399" upper="2.44346095279" effort="150" velocity="12.0"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <link name="rh_lowerleg">
    <!-- lower leg (0.881 kg) with the 1e-6 kg dummy foot inertial of the upstream description -->
    <inertial>
      <origin xyz="0.12540025039699162 -3.999995459710034e-05 9.999988649275086e-05" rpy="0 0 0"/>
      <mass value="0.881001"/>
      <inertia ixx="0.0004710000000115804" ixy="-5.9000008823994884e-05" ixz="9.000022059979859e-06" iyy="0.012561048664314772" iyz="-9.999999960097976e-07" izz="0.012331048664306373"/>
    </inertial>
  </link>
  <joint name="rh_foot_joint" type="fixed">
    <parent link="rh_lowerleg"/>
    <child link="rh_foot"/>
    <origin xyz="0.346 0 0" rpy="1.57079632679 0 -1.57079632679"/>
  </joint>
  <link name="rh_foot"/>
</robot>

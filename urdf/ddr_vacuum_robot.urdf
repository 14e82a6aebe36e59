<?xml version="1.0"?>
<!--
  Direct-drive vacuum wafer-handling robot: paper Table I, read as docs/model.md.
  Planar SCARA-type arm in the horizontal plane; two coaxial direct-drive motors at the base.
  ASSUMED layout (the paper does not settle it): motor 1 turns the upper arm (absolute angle
  theta1), motor 2 turns the forearm through a 1:1 belt inside the upper arm (absolute angle
  theta2), and a second belt keeps the end effector radial (absolute angle (theta1+theta2)/2).
  In Pinocchio's relative joint coordinates q1 = theta1, q2 = theta2 - theta1 and the wrist is a
  mimic of the elbow with multiplier -0.5.
  The two rotor (motor + hub) inertias of Table I, 1.34e-3 and 1.74e-3 kg m^2, are NOT in this file:
  they act on the absolute motor angles and are added in motor coordinates by ddrobot.RobotModel
  (scenario key robot.rotor_inertia). Putting them in <joint> armature would attach rotor 2 to the
  relative elbow angle, which is wrong.
  Units: SI (m, kg, kg m^2, rad). Gravity is along the joint axes and does no work.
-->
<robot name="ddr_vacuum_robot">

  <material name="base_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="arm_blue"><color rgba="0.20 0.45 0.80 1"/></material>
  <material name="arm_orange"><color rgba="0.90 0.55 0.15 1"/></material>
  <material name="effector_green"><color rgba="0.25 0.70 0.35 1"/></material>
  <material name="wafer_silver"><color rgba="0.80 0.80 0.88 1"/></material>

  <!-- Fixed base: the motor housing. Its inertia does not enter the dynamics of a fixed base;
       ASSUMED values only keep the file complete. -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 -0.10" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.10" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.20"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>

  <!-- Joint 1: motor 1, absolute angle of the upper arm. Angles are never wrapped: the limits
       (+-4 pi, ASSUMED) only bound the stroke. Velocity 1000 rad/s and effort 10000 N m on every
       joint say "no limit of the URDF's own" (ddrobot checks every reference against the URDF's
       limits): the drives' peak torque is plant.torque_limit and sim.max_velocity ends a run. -->
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-12.566370614359172" upper="12.566370614359172" effort="10000" velocity="1000"/>
  </joint>

  <!-- Link 1, upper arm: L1 = 0.25 m, m1 = 2.32 kg, I1 = 3.45e-3 kg m^2 about its CG (Table I).
       ASSUMED: CG at mid-length (0.125 m; Table I gives none); Ixx = 0.2 Izz and Iyy = Izz for a
       bar along x (positive, triangle inequality holds; they do not enter the planar dynamics). -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.125 0 0" rpy="0 0 0"/>
      <mass value="2.32"/>
      <inertia ixx="0.00069" ixy="0" ixz="0" iyy="0.00345" iyz="0" izz="0.00345"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0.015" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.03 0.06 0.25"/></geometry>
      <material name="arm_blue"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.03"/></geometry>
      <material name="arm_blue"/>
    </visual>
  </link>

  <!-- Joint 2: the elbow, relative angle q2 = theta2 - theta1 = -2 beta. The paper's move needs
       beta up to 1.90 rad, so q2 reaches -3.79 rad and crosses -pi at r = 0.36 m. Limits
       [-2 pi + 0.01, -0.01] rad (epsilon = 0.01 rad ASSUMED) keep the arm on its branch
       beta in (0, pi). ASSUMED: the forearm sits 0.03 m above the upper arm (visual only). -->
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.25 0 0.03" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.273185307179586" upper="-0.01" effort="10000" velocity="1000"/>
  </joint>

  <!-- Link 2, forearm: L2 = 0.25 m, m2 = 1.69 kg, I2 = 2.25e-3 kg m^2 about its CG (Table I).
       ASSUMED: CG at mid-length (0.125 m); Ixx = 0.2 Izz, Iyy = Izz. -->
  <link name="forearm">
    <inertial>
      <origin xyz="0.125 0 0" rpy="0 0 0"/>
      <mass value="1.69"/>
      <inertia ixx="0.00045" ixy="0" ixz="0" iyy="0.00225" iyz="0" izz="0.00225"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0.015" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.03 0.05 0.25"/></geometry>
      <material name="arm_orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.03"/></geometry>
      <material name="arm_orange"/>
    </visual>
  </link>

  <!-- Joint 3: the wrist, kept radial by a belt: absolute angle (theta1 + theta2)/2, i.e. the
       relative wrist angle is -0.5 times the elbow angle (ASSUMED belt layout, docs/model.md).
       Limits follow from the elbow's: [0.005, pi - 0.005] rad. -->
  <joint name="wrist" type="revolute">
    <parent link="forearm"/>
    <child link="end_effector"/>
    <origin xyz="0.25 0 0.03" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.005" upper="3.1365926535897932" effort="10000" velocity="1000"/>
    <mimic joint="elbow" multiplier="-0.5" offset="0"/>
  </joint>

  <!-- Link 3, end effector: L3 = 0.36 m wrist to wafer centre, m3 = 2.73 kg, I3 = 1.99e-3 kg m^2
       about its CG (Table I). ASSUMED: CG at mid-length (0.18 m); Ixx = 0.2 Izz, Iyy = Izz. -->
  <link name="end_effector">
    <inertial>
      <origin xyz="0.18 0 0" rpy="0 0 0"/>
      <mass value="2.73"/>
      <inertia ixx="0.000398" ixy="0" ixz="0" iyy="0.00199" iyz="0" izz="0.00199"/>
    </inertial>
    <visual>
      <origin xyz="0.13 0 0.01" rpy="0 1.5707963267948966 0"/>
      <geometry><box size="0.01 0.04 0.26"/></geometry>
      <material name="effector_green"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.02"/></geometry>
      <material name="effector_green"/>
    </visual>
  </link>

  <!-- The wafer: a fixed child of the end effector at the wafer centre, 0.36 m from the wrist. -->
  <joint name="wafer_mount" type="fixed">
    <parent link="end_effector"/>
    <child link="wafer"/>
    <origin xyz="0.36 0 0.02" rpy="0 0 0"/>
  </joint>

  <!-- Payload: a 200 mm silicon wafer. Table I gives its CG inertia 0.29e-3 kg m^2; the mass
       0.058 kg is ASSUMED as the 100 mm radius disk with that inertia (m r^2 / 2). In-plane
       Ixx = Iyy = 0.145e-3 kg m^2 (thin disk, m (3 r^2 + h^2) / 12 with h = 0.775 mm). -->
  <link name="wafer">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.058"/>
      <inertia ixx="0.000145003" ixy="0" ixz="0" iyy="0.000145003" iyz="0" izz="0.00029"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.002"/></geometry>
      <material name="wafer_silver"/>
    </visual>
  </link>
</robot>

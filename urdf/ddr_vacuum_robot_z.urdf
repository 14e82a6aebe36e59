<?xml version="1.0"?>
<!--
  Three-axis theta-R-Z direct-drive vacuum wafer handler: the Table I arm of ddr_vacuum_robot.urdf
  (same links, belt layout and wafer) carried by a vertical Z lift, as every commercial handler
  has (docs/model.md, "The theta-R-Z handler").
  Motors, in the order of the joints: the Z lift (prismatic, position in m, force in N), then
  motors 1 and 2 of the arm (absolute angles, rad, torques in N m). In Pinocchio's joint
  coordinates z, q1 = theta1, q2 = theta2 - theta1 and the wrist mimics the elbow (-0.5).
  ASSUMED Z axis (the paper has none): a direct-drive linear motor lifting the arm's housing
  and its two motors, a carriage of 8.0 kg (housing, two motors, bearings; the linear motor's
  forcer is the "rotor" side, 1.5 kg, set by the scenario's robot.rotor_inertia in kg), travel
  0 to 0.1 m, peak force 600 N (the lift holds (8.0 + 6.8) kg x 9.81 = 145 N against gravity),
  speed up to 0.5 m/s. Gravity is -9.81 m/s^2 along z: it loads the Z axis only (the arm's joint
  axes are vertical) and its reaction to the arm's motion does not (a horizontal arm).
  Units: SI (m, kg, kg m^2, rad).
-->
<robot name="ddr_vacuum_robot_z">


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
      <origin xyz="0 0 -0.20" rpy="0 0 0"/>
      <geometry><cylinder radius="0.12" length="0.20"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>

    <!-- The Z lift: a prismatic joint along z, travel 0 to 0.1 m (ASSUMED). -->
  <joint name="z_lift" type="prismatic">
    <parent link="base_link"/>
    <child link="carriage"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.1" effort="600" velocity="0.5"/>
  </joint>

  <!-- The carriage: the arm's housing with motors 1 and 2 (ASSUMED 8.0 kg, a solid cylinder of radius 0.08 m
       and height 0.1 m below the shoulder). -->
  <link name="carriage">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.0195" ixy="0" ixz="0" iyy="0.0195" iyz="0" izz="0.0256"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>

<!-- Joint 1: motor 1, absolute angle of the upper arm. Angles are never wrapped: the limits
       (+-4 pi, ASSUMED) only bound the stroke. Velocity 1000 rad/s and effort 10000 N m on every
       joint say "no limit of the URDF's own" (ddrobot checks every reference against the URDF's
       limits): the drives' peak torque is plant.torque_limit and sim.max_velocity ends a run. -->
  <joint name="shoulder" type="revolute">
    <parent link="carriage"/>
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

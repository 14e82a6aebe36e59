<?xml version="1.0"?>
<!--
  A 4-axis SCARA with a prismatic Z: shoulder and elbow about vertical axes, a quill (ball screw or
  linear motor) moving the tool vertically, and a roll about the quill. Not from example-robot-data:
  the test robot of ddrobot's derived defaults (docs/model.md "Defaults of any robot").

  Every value is ASSUMED (a generic 0.45 m reach SCARA of the 3 kg payload class; no datasheet):
  link lengths, masses, limits. Inertias are those of solid boxes and cylinders of the stated sizes
  about their centres of gravity (physically valid: positive, triangle inequality), so the values
  can be recomputed from the comments. Gravity (Pinocchio's default, -9.81 m/s² along z) loads the
  Z axis only; the other three axes are vertical and gravity does no work on them.

  Motors, in joint order: 1 shoulder (rad, N m), 2 elbow (rad, N m), 3 z (m, N), 4 roll (rad, N m).
-->
<robot name="scara_4axis">
  <link name="base_link">
    <!-- ASSUMED: a 12 kg column, box 0.2 x 0.2 x 0.4 m, CG at half height (fixed: no motor moves it) -->
    <inertial>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <mass value="12.0"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.08"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <geometry><box size="0.2 0.2 0.4"/></geometry>
    </visual>
  </link>

  <!-- ASSUMED limits: +-2.6 rad (150 deg), 6 rad/s, 60 N m peak -->
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" velocity="6.0" effort="60.0"/>
  </joint>

  <link name="upper_arm">
    <!-- ASSUMED: 4.0 kg, L1 = 0.25 m; a solid box 0.25 x 0.08 x 0.06 m centred at mid-length:
         ixx = m (0.08² + 0.06²)/12, iyy = m (0.25² + 0.06²)/12, izz = m (0.25² + 0.08²)/12 -->
    <inertial>
      <origin xyz="0.125 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0033333" ixy="0" ixz="0" iyy="0.022033" iyz="0" izz="0.022967"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0" rpy="0 0 0"/>
      <geometry><box size="0.25 0.08 0.06"/></geometry>
    </visual>
  </link>

  <!-- ASSUMED limits: +-2.5 rad, 7 rad/s, 30 N m peak -->
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" velocity="7.0" effort="30.0"/>
  </joint>

  <link name="forearm">
    <!-- ASSUMED: 2.5 kg, L2 = 0.2 m; a solid box 0.2 x 0.07 x 0.05 m centred at mid-length:
         ixx = m (0.07² + 0.05²)/12, iyy = m (0.2² + 0.05²)/12, izz = m (0.2² + 0.07²)/12 -->
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.0015417" ixy="0" ixz="0" iyy="0.0088542" iyz="0" izz="0.0093542"/>
    </inertial>
    <visual>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.2 0.07 0.05"/></geometry>
    </visual>
  </link>

  <!-- ASSUMED: a 0.15 m stroke downwards from the forearm (z = 0 at the top), 1 m/s, 200 N peak
       (the quill and tool weigh 12.8 N) -->
  <joint name="z" type="prismatic">
    <parent link="forearm"/>
    <child link="quill"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.15" upper="0.0" velocity="1.0" effort="200.0"/>
  </joint>

  <link name="quill">
    <!-- ASSUMED: 0.8 kg, a solid steel-like cylinder r = 0.01 m, 0.3 m long, centred on the joint:
         ixx = iyy = m (3 r² + L²)/12, izz = m r²/2 -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00602" ixy="0" ixz="0" iyy="0.00602" iyz="0" izz="0.00004"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01" length="0.3"/></geometry>
    </visual>
  </link>

  <!-- ASSUMED limits: +-6.28 rad, 12 rad/s, 5 N m peak; at the quill's lower end -->
  <joint name="roll" type="revolute">
    <parent link="quill"/>
    <child link="tool"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28" upper="6.28" velocity="12.0" effort="5.0"/>
  </joint>

  <link name="tool">
    <!-- ASSUMED: a 0.5 kg flange and gripper, a solid cylinder r = 0.03 m, h = 0.05 m below the roll
         joint: ixx = iyy = m (3 r² + h²)/12, izz = m r²/2 -->
    <inertial>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.00021667" ixy="0" ixz="0" iyy="0.00021667" iyz="0" izz="0.000225"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.05"/></geometry>
    </visual>
  </link>

  <!-- the tool centre point, 0.05 m below the roll joint (the frame the tool metrics follow) -->
  <joint name="tcp_joint" type="fixed">
    <parent link="tool"/>
    <child link="tcp"/>
    <origin xyz="0 0 -0.05" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>
</robot>

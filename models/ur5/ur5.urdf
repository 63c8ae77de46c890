<?xml version="1.0"?>
<!--
  UR5 (CB3) written from its published parameters, primitive shapes only (loads offline).

  Kinematics: the standard Denavit-Hartenberg table of Universal Robots,
      d     = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]  m
      a     = [0, -0.425, -0.39225, 0, 0, 0]               m
      alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]                 rad
  so that X_{i-1,i}(q_i) = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), with DH frame 0 = base_link.
  Link frames follow the ROS-Industrial ur_description (ROS 2) convention: link i's frame is
  DH frame i-1 moved by Tz(d_i) Rz(q_i), i.e. its origin is on joint i's axis and its z axis is
  that axis.  Joint i+1's origin in link i is then the fixed part Tx(a_i) Rx(alpha_i) Tz(d_{i+1}).
  tool0 is DH frame 6 (the flange frame), which coincides with wrist_3_link's frame.
  Unlike ur_description, base_link here IS DH frame 0 (no 180 degree yaw of the base).

  Inertia: masses, centres of mass (in the link frames above) and cylinder-approximation
  inertia tensors of ur_description config/ur5/physical_parameters.yaml; the forearm mass is the
  2.275 kg that its tensor was computed with.
  Limits: +-2 pi on every joint, 3.15 rad/s, effort 150 N m (shoulder, elbow) and 28 N m (wrists).
  Reflected rotor inertia 0.1 kg m^2 per joint (see the transmissions).
  Geometry: visual cylinders only (no collision geometry on the arm).
-->
<robot name="ur5" xmlns:drake="http://drake.mit.edu">
  <material name="ur_grey"><color rgba="0.7 0.7 0.72 1"/></material>
  <material name="ur_blue"><color rgba="0.35 0.55 0.8 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.004433333" ixy="0" ixz="0" iyy="0.004433333" iyz="0" izz="0.0072"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.08"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>

  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 -0.00193 -0.02561" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.014972358333333331" ixy="0" ixz="0" iyy="0.014972358333333331" iyz="0"
               izz="0.01040625"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.04 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>

  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.2125 0 0.11336" rpy="0 1.5707963267948966 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.13388583541666665" ixy="0" ixz="0" iyy="0.13388583541666665" iyz="0"
               izz="0.0151074"/>
    </inertial>
    <visual>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.425"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.425 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.14"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>

  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.24225 0 0.0265" rpy="0 1.5707963267948966 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.031216803515624995" ixy="0" ixz="0" iyy="0.031216803515624995" iyz="0"
               izz="0.004095"/>
    </inertial>
    <visual>
      <origin xyz="-0.196125 0 0.0165" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.038" length="0.39225"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>

  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 -0.01634 -0.0018" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.002013889583333333" ixy="0" ixz="0" iyy="0.002013889583333333" iyz="0"
               izz="0.0021942"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>

  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0.01634 -0.0018" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.0018310395833333333" ixy="0" ixz="0" iyy="0.0018310395833333333" iyz="0"
               izz="0.0021942"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.11"/></geometry>
      <material name="ur_blue"/>
    </visual>
  </link>

  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 -0.001159" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="8.062475833333332e-05" ixy="0" ixz="0" iyy="8.062475833333332e-05" iyz="0"
               izz="0.0001321171875"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.0175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.035"/></geometry>
      <material name="ur_grey"/>
    </visual>
  </link>

  <!-- The flange frame (DH frame 6): z out of the flange. Massless, welded to wrist_3_link. -->
  <link name="tool0"/>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0.10915" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.15"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.09465 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.15"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.0823 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.15"/>
  </joint>
  <joint name="tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- One actuator per joint; its PD gains are set in code (maples_drake.systems.robot_plant).
       Each joint's reflected rotor inertia is 0.1 kg m^2 (rotor_inertia x gear_ratio^2), the
       joint armature of MuJoCo Menagerie's UR5e; UR does not publish it. It makes the light
       wrists well conditioned for a discrete plant with a large time step. -->
  <transmission name="shoulder_pan_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pan_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_pan_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
  <transmission name="shoulder_lift_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_lift_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_lift_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
  <transmission name="elbow_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="elbow_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="elbow_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
  <transmission name="wrist_1_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_1_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_1_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
  <transmission name="wrist_2_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_2_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_2_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
  <transmission name="wrist_3_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_3_joint">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_3_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
  </transmission>
</robot>

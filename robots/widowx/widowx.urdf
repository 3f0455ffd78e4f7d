<?xml version="1.0"?>
<!-- WidowX arm (hybridmp). Kinematics: WidowX kinematic table of the paper authors' configuration.
     Collision/visual geometry: primitives fitted to the vendor link meshes so that they enclose them
     (0.5 mm padding); see README.md and robots/check_enclosure.py. -->
<robot name="widowx">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <link name="arm_base_link">
    <visual>
      <origin xyz="0 0 0.00238" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1033" length="0.00577"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.04688" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07915" length="0.08525"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.00238" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1033" length="0.00577"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.04688" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07915" length="0.08525"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.04688" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="shoulder_link">
    <visual>
      <origin xyz="0 0 -0.03838" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05551" length="0.00577"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.018" rpy="0 0 0"/>
      <geometry><box size="0.02902 0.052 0.037"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.03838" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05551" length="0.00577"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.018" rpy="0 0 0"/>
      <geometry><box size="0.02902 0.052 0.037"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 -0.018" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="biceps_link">
    <visual>
      <origin xyz="0 0 0.04814" rpy="0 0 0"/>
      <geometry><box size="0.05156 0.048 0.12886"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.01749 0 0.13881" rpy="0 0 0"/>
      <geometry><box size="0.08653 0.04202 0.0545"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04814" rpy="0 0 0"/>
      <geometry><box size="0.05156 0.048 0.12886"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.01749 0 0.13881" rpy="0 0 0"/>
      <geometry><box size="0.08653 0.04202 0.0545"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.01749 0 0.13881" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="forearm_link">
    <visual>
      <origin xyz="0 0 0.01376" rpy="0 0 0"/>
      <geometry><box size="0.023 0.045 0.03351"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.09201" rpy="0 0 0"/>
      <geometry><box size="0.04696 0.04202 0.12503"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01376" rpy="0 0 0"/>
      <geometry><box size="0.023 0.045 0.03351"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.09201" rpy="0 0 0"/>
      <geometry><box size="0.04696 0.04202 0.12503"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.09201" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="wrist_1_link">
    <visual>
      <origin xyz="0 0 0.01375" rpy="0 0 0"/>
      <geometry><box size="0.023 0.045 0.0335"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="-0.01213 0 0.05167" rpy="0 0 0"/>
      <geometry><box size="0.04725 0.02702 0.04436"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01375" rpy="0 0 0"/>
      <geometry><box size="0.023 0.045 0.0335"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.01213 0 0.05167" rpy="0 0 0"/>
      <geometry><box size="0.04725 0.02702 0.04436"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.01213 0 0.05167" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="wrist_2_link">
    <visual>
      <origin xyz="-0.01213 0 0.02474" rpy="0 0 0"/>
      <geometry><box size="0.04725 0.02702 0.04754"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="-0.01213 0 0.02474" rpy="0 0 0"/>
      <geometry><box size="0.04725 0.02702 0.04754"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.01213 0 0.02474" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <link name="wrist_3_dummy_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/>
    </inertial>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="arm_base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.125" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.617" upper="2.617" effort="10" velocity="2"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="shoulder_link"/>
    <child link="biceps_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.571" upper="1.571" effort="10" velocity="2"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="biceps_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.04825 0 0.14203" rpy="0 1.570795 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.571" upper="1.571" effort="10" velocity="2"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.14203" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.745" upper="1.745" effort="10" velocity="2"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.0715" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.617" upper="2.617" effort="10" velocity="2"/>
  </joint>
  <joint name="joint_6_dummy" type="fixed">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_dummy_link"/>
    <origin xyz="0.01 0 0.03" rpy="0 0 0"/>
  </joint>
</robot>

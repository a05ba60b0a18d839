<?xml version="1.0"?>
<!-- A 3-joint roll-pitch-pitch arm hanging below the UAV body: 0.42 m from the roll joint to the
     tool tip, 0.30 kg. The body is the kit's default (1.5 kg). Joints: roll about x at 0.05 m
     below the body CoM, a shoulder and an elbow about y; a 0.05 kg gripper and its tip are fixed
     to the forearm (the tip is the tool link). Limits of small hobby servos. -->
<robot name="arm3">
  <link name="body">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="1.5"/>
      <inertia ixx="0.015" ixy="0.0" ixz="0.0" iyy="0.015" iyz="0.0" izz="0.028"/>
    </inertial>
  </link>
  <joint name="roll" type="revolute">
    <parent link="body"/>
    <child link="roll_link"/>
    <origin xyz="0.0 0.0 -0.05" rpy="0.0 0.0 0.0"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit lower="-1.5708" upper="1.5708" effort="4.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="roll_link">
    <inertial>
      <origin xyz="0.0 0.0 -0.02" rpy="0.0 0.0 0.0"/>
      <mass value="0.05"/>
      <inertia ixx="1.2e-05" ixy="0.0" ixz="0.0" iyy="1.2e-05" iyz="0.0" izz="1e-05"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="roll_link"/>
    <child link="upper_arm"/>
    <origin xyz="0.0 0.0 -0.04" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-2.0" upper="2.0" effort="4.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.0 0.0 -0.09" rpy="0.0 0.0 0.0"/>
      <mass value="0.12"/>
      <inertia ixx="0.00033" ixy="0.0" ixz="0.0" iyy="0.00033" iyz="0.0" izz="1.35e-05"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.0 0.0 -0.18" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-2.4" upper="2.4" effort="2.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0.0 0.0 -0.08" rpy="0.0 0.0 0.0"/>
      <mass value="0.08"/>
      <inertia ixx="0.000174" ixy="0.0" ixz="0.0" iyy="0.000174" iyz="0.0" izz="5.8e-06"/>
    </inertial>
  </link>
  <joint name="gripper_mount" type="fixed">
    <parent link="forearm"/>
    <child link="gripper"/>
    <origin xyz="0.0 0.0 -0.16" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="gripper">
    <inertial>
      <origin xyz="0.0 0.0 -0.02" rpy="0.0 0.0 0.0"/>
      <mass value="0.05"/>
      <inertia ixx="1.2e-05" ixy="0.0" ixz="0.0" iyy="1.2e-05" iyz="0.0" izz="1e-05"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="gripper"/>
    <child link="tip"/>
    <origin xyz="0.0 0.0 -0.04" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="tip"/>
</robot>

<?xml version="1.0"?>
<!-- A 4-joint yaw-roll-pitch-wrist arm hanging below the UAV body: 0.39 m from the yaw joint to
     the tool, 0.29 kg. The body is the kit's default (1.5 kg). Joints: a base yaw about z at
     0.05 m below the body CoM; a shoulder about the yaw link's x (written as -y in a frame turned
     by rpy yaw = +90 deg) and an elbow about its y (written as x in that frame); a wrist about
     (0, 1, 1)/sqrt(2) (the frame turned back by rpy yaw = -90 deg). With the shoulder about x
     the arm can roll the EE at the hanging posture (a yaw-pitch-pitch arm cannot). The upper arm's inertia has its own rpy and the wrist link full products
     of inertia, so every rotation of the reader is used. The tool link is fixed to the wrist. -->
<robot name="arm4">
  <link name="body">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="1.5"/>
      <inertia ixx="0.015" ixy="0.0" ixz="0.0" iyy="0.015" iyz="0.0" izz="0.028"/>
    </inertial>
  </link>
  <joint name="yaw" type="revolute">
    <parent link="body"/>
    <child link="yaw_link"/>
    <origin xyz="0.0 0.0 -0.05" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.9" upper="2.9" effort="2.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="yaw_link">
    <inertial>
      <origin xyz="0.0 0.0 -0.015" rpy="0.0 0.0 0.0"/>
      <mass value="0.06"/>
      <inertia ixx="1e-05" ixy="0.0" ixz="0.0" iyy="1e-05" iyz="0.0" izz="1.2e-05"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="yaw_link"/>
    <child link="upper_arm"/>
    <origin xyz="0.0 0.0 -0.03" rpy="0.0 0.0 1.5707963267948966"/>
    <axis xyz="0.0 -1.0 0.0"/>
    <limit lower="-2.0" upper="2.0" effort="4.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.0 0.0 -0.08" rpy="0.0 0.0 0.4"/>
      <mass value="0.11"/>
      <inertia ixx="0.00024" ixy="0.0" ixz="0.0" iyy="0.00023" iyz="0.0" izz="1.2e-05"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.0 0.0 -0.16" rpy="0.0 0.0 0.0"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit lower="-2.4" upper="2.4" effort="2.5" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="forearm">
    <inertial>
      <origin xyz="0.0 0.0 -0.07" rpy="0.0 0.0 0.0"/>
      <mass value="0.07"/>
      <inertia ixx="0.00012" ixy="0.0" ixz="0.0" iyy="0.00012" iyz="0.0" izz="5e-06"/>
    </inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="forearm"/>
    <child link="wrist_link"/>
    <origin xyz="0.0 0.0 -0.14" rpy="0.0 0.0 -1.5707963267948966"/>
    <axis xyz="0.0 1.0 1.0"/>
    <limit lower="-1.6" upper="1.6" effort="1.0" velocity="8.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.0 0.01 -0.03" rpy="0.0 0.0 0.0"/>
      <mass value="0.05"/>
      <inertia ixx="2e-05" ixy="0.0" ixz="0.0" iyy="1.8e-05" iyz="2e-06" izz="1.2e-05"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="wrist_link"/>
    <child link="tool"/>
    <origin xyz="0.0 0.0 -0.06" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="tool"/>
</robot>

<?xml version="1.0"?>
<!-- The kit's default arm (docs/model.md, "The arm"): a roll-tilt wrist hanging below the UAV
     body, with the defaults of params.py (BodyParams, ArmParams) written exactly (Python's repr).
     Joint 1 "roll" about x_B at d0 = 0.05 m below the body CoM; joint 2 "tilt" about the roll
     link's y at l1 = 0.15 m below it; the tool point l2 = 0.25 m below joint 2. Both joints are
     continuous (the default arm has no position limits); velocity and effort are the kit's
     defaults (500 rad/s, arm.tau_max 5 N.m), damping is arm.friction (0.01 N.m.s/rad).
     load_arm(...).chain(body.m, body.I, payload.m) gives chain.arm_chain's numbers bit for bit. -->
<robot name="paper_arm">
  <link name="body">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="1.5"/>
      <inertia ixx="0.015" ixy="0.0" ixz="0.0" iyy="0.015" iyz="0.0" izz="0.028"/>
    </inertial>
  </link>
  <joint name="roll" type="continuous">
    <parent link="body"/>
    <child link="roll_link"/>
    <origin xyz="0.0 0.0 -0.05" rpy="0.0 0.0 0.0"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit effort="5.0" velocity="500.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="roll_link">
    <inertial>
      <origin xyz="0.0 0.0 -0.075" rpy="0.0 0.0 0.0"/>
      <mass value="0.15"/>
      <inertia ixx="0.00028125" ixy="0.0" ixz="0.0" iyy="0.00028125" iyz="0.0" izz="7.5e-06"/>
    </inertial>
  </link>
  <joint name="tilt" type="continuous">
    <parent link="roll_link"/>
    <child link="tilt_link"/>
    <origin xyz="0.0 0.0 -0.15" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="5.0" velocity="500.0"/>
    <dynamics damping="0.01"/>
  </joint>
  <link name="tilt_link">
    <inertial>
      <origin xyz="0.0 0.0 -0.125" rpy="0.0 0.0 0.0"/>
      <mass value="0.1"/>
      <inertia ixx="0.00052083" ixy="0.0" ixz="0.0" iyy="0.00052083" iyz="0.0" izz="5e-06"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="tilt_link"/>
    <child link="tool"/>
    <origin xyz="0.0 0.0 -0.25" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="tool"/>
</robot>

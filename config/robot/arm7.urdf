<?xml version="1.0"?>
<!-- A 7-DoF anthropomorphic arm holding a racket, link lengths of an adult arm.
     Base frame: the shoulder (x forward towards the table, y left, z up); at q = 0 the arm
     hangs down (-z). Joints: 3 at the shoulder (flexion about y, abduction about x, rotation
     about the upper arm), the elbow (about y), and 3 at the wrist (pronation about the
     forearm, flexion about y, deviation about x). Upper arm 0.30 m, forearm 0.27 m, hand to
     the blade's centre 0.20 m. The racket frame sits at the centre of the blade; its z axis
     is the face normal. Zero offsets: the humeral rotation and the pronation are measured
     from -90 deg, and flexions are positive forwards, so that the paper's joint box
     (section 2) is a forehand ready posture of this arm. -->
<robot name="ttbot_arm7">
  <link name="shoulder"/>
  <link name="shoulder_pitch"><inertial><mass value="0.5"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="shoulder_roll"><inertial><mass value="0.5"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="upper_arm"><inertial><origin xyz="0 0 -0.15"/><mass value="1.5"/><inertia ixx="0.002" iyy="0.012" izz="0.012" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="forearm"><inertial><origin xyz="0 0 -0.14"/><mass value="1.0"/><inertia ixx="0.001" iyy="0.007" izz="0.007" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="wrist_roll"><inertial><mass value="0.3"/><inertia ixx="0.0005" iyy="0.0005" izz="0.0005" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="wrist_pitch"><inertial><mass value="0.2"/><inertia ixx="0.0003" iyy="0.0003" izz="0.0003" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="hand"><inertial><origin xyz="0 0 -0.08"/><mass value="0.25"/><inertia ixx="0.0005" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="racket"/>

  <joint name="j1_shoulder_flexion" type="revolute">
    <parent link="shoulder"/><child link="shoulder_pitch"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.0472" upper="3.1416" velocity="8.0" effort="80"/>
  </joint>
  <joint name="j2_shoulder_abduction" type="revolute">
    <parent link="shoulder_pitch"/><child link="shoulder_roll"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.0944" upper="0.5236" velocity="8.0" effort="80"/>
  </joint>
  <joint name="j3_shoulder_rotation" type="revolute">
    <parent link="shoulder_roll"/><child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 -1.5708"/><axis xyz="0 0 1"/>
    <limit lower="-0.5236" upper="2.618" velocity="10.0" effort="60"/>
  </joint>
  <joint name="j4_elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0 0 -0.30" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.4435" velocity="10.0" effort="60"/>
  </joint>
  <joint name="j5_wrist_pronation" type="revolute">
    <parent link="forearm"/><child link="wrist_roll"/>
    <origin xyz="0 0 -0.27" rpy="0 0 -1.5708"/><axis xyz="0 0 1"/>
    <limit lower="-1.5708" upper="2.618" velocity="12.0" effort="20"/>
  </joint>
  <joint name="j6_wrist_flexion" type="revolute">
    <parent link="wrist_roll"/><child link="wrist_pitch"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" velocity="12.0" effort="20"/>
  </joint>
  <joint name="j7_wrist_deviation" type="revolute">
    <parent link="wrist_pitch"/><child link="hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.5236" upper="1.0472" velocity="12.0" effort="20"/>
  </joint>
  <joint name="racket_mount" type="fixed">
    <parent link="hand"/><child link="racket"/>
    <origin xyz="0 0 -0.20" rpy="0 1.5708 0"/>
  </joint>
</robot>

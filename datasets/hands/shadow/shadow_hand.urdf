<?xml version="1.0"?>
<!--
  The Shadow Dexterous Hand (right), multigrasp's default hand.
  Written by the multigrasp project from the kinematic facts of Shadow Robot Company's
  BSD-3-Clause description of the hand (joint origins, axes, limits); the collision
  geometry is our own simplification into capsules and boxes. Metres, radians.
  Palm frame: +z along the fingers, +x toward the first finger and thumb, palm face -y;
  every flexion joint turns about +x, positive flexion bends toward -y.
  J1 of FF/MF/RF/LF mimics J2 (the real hand couples them by a tendon).
-->
<robot name="shadow_hand_right">

  <!-- Forearm and wrist (no collision geometry: synthesis roots the hand at the palm) -->
  <link name="forearm">
    <inertial><origin xyz="0 0 0.09"/><mass value="1.8"/><inertia ixx="6.720e-03" ixy="0" ixz="0" iyy="6.720e-03" iyz="0" izz="1.440e-03"/></inertial>
  </link>
  <link name="wrist">
    <inertial><origin xyz="0 0 0.029"/><mass value="0.1"/><inertia ixx="1.313e-05" ixy="0" ixz="0" iyy="1.313e-05" iyz="0" izz="1.125e-05"/></inertial>
  </link>
  <joint name="WRJ2" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0 -0.01 0.213"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.524" upper="0.175" effort="10" velocity="2"/>
  </joint>
  <link name="palm">
    <inertial><origin xyz="0 0 0.035"/><mass value="0.3"/><inertia ixx="3.175e-04" ixy="0" ixz="0" iyy="3.175e-04" iyz="0" izz="1.350e-04"/></inertial>
    <collision><origin xyz="0.011 0 0.038"/><geometry><box size="0.064 0.022 0.098"/></geometry></collision>
    <collision><origin xyz="-0.032 0 0.014"/><geometry><box size="0.022 0.022 0.05"/></geometry></collision>
  </link>
  <joint name="WRJ1" type="revolute">
    <parent link="wrist"/>
    <child link="palm"/>
    <origin xyz="0 0 0.034"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.698" upper="0.489" effort="30" velocity="2"/>
  </joint>

  <!-- FF -->
  <link name="ffknuckle">
    <inertial><origin xyz="0 0 0"/><mass value="0.008"/><inertia ixx="1.947e-07" ixy="0" ixz="0" iyy="1.947e-07" iyz="0" izz="2.560e-07"/></inertial>
  </link>
  <joint name="FFJ4" type="revolute">
    <parent link="palm"/>
    <child link="ffknuckle"/>
    <origin xyz="0.033 0 0.095"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.349" upper="0.349" effort="2" velocity="2"/>
  </joint>
  <link name="ffproximal">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.03"/><inertia ixx="5.812e-06" ixy="0" ixz="0" iyy="5.812e-06" iyz="0" izz="1.500e-06"/></inertial>
    <collision><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.01" length="0.045"/></geometry></collision>
  </link>
  <joint name="FFJ3" type="revolute">
    <parent link="ffknuckle"/>
    <child link="ffproximal"/>
    <origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.262" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="ffmiddle">
    <inertial><origin xyz="0 0 0.0125"/><mass value="0.017"/><inertia ixx="1.157e-06" ixy="0" ixz="0" iyy="1.157e-06" iyz="0" izz="5.440e-07"/></inertial>
    <collision><origin xyz="0 0 0.0125"/><geometry><capsule radius="0.008" length="0.025"/></geometry></collision>
  </link>
  <joint name="FFJ2" type="revolute">
    <parent link="ffproximal"/>
    <child link="ffmiddle"/>
    <origin xyz="0 0 0.045"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="ffdistal">
    <inertial><origin xyz="0 0 0.012"/><mass value="0.012"/><inertia ixx="7.680e-07" ixy="0" ixz="0" iyy="7.680e-07" iyz="0" izz="3.840e-07"/></inertial>
    <collision><origin xyz="0 0 0.009"/><geometry><capsule radius="0.008" length="0.018"/></geometry></collision>
  </link>
  <joint name="FFJ1" type="revolute">
    <parent link="ffmiddle"/>
    <child link="ffdistal"/>
    <origin xyz="0 0 0.025"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
    <mimic joint="FFJ2" multiplier="1" offset="0"/>
  </joint>
  <link name="fftip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1.333e-09" ixy="0" ixz="0" iyy="1.333e-09" iyz="0" izz="2.000e-09"/></inertial>
  </link>
  <joint name="fftip" type="fixed">
    <parent link="ffdistal"/>
    <child link="fftip"/>
    <origin xyz="0 0 0.026"/>
  </joint>

  <!-- MF -->
  <link name="mfknuckle">
    <inertial><origin xyz="0 0 0"/><mass value="0.008"/><inertia ixx="1.947e-07" ixy="0" ixz="0" iyy="1.947e-07" iyz="0" izz="2.560e-07"/></inertial>
  </link>
  <joint name="MFJ4" type="revolute">
    <parent link="palm"/>
    <child link="mfknuckle"/>
    <origin xyz="0.011 0 0.099"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.349" upper="0.349" effort="2" velocity="2"/>
  </joint>
  <link name="mfproximal">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.03"/><inertia ixx="5.812e-06" ixy="0" ixz="0" iyy="5.812e-06" iyz="0" izz="1.500e-06"/></inertial>
    <collision><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.01" length="0.045"/></geometry></collision>
  </link>
  <joint name="MFJ3" type="revolute">
    <parent link="mfknuckle"/>
    <child link="mfproximal"/>
    <origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.262" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="mfmiddle">
    <inertial><origin xyz="0 0 0.0125"/><mass value="0.017"/><inertia ixx="1.157e-06" ixy="0" ixz="0" iyy="1.157e-06" iyz="0" izz="5.440e-07"/></inertial>
    <collision><origin xyz="0 0 0.0125"/><geometry><capsule radius="0.008" length="0.025"/></geometry></collision>
  </link>
  <joint name="MFJ2" type="revolute">
    <parent link="mfproximal"/>
    <child link="mfmiddle"/>
    <origin xyz="0 0 0.045"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="mfdistal">
    <inertial><origin xyz="0 0 0.012"/><mass value="0.012"/><inertia ixx="7.680e-07" ixy="0" ixz="0" iyy="7.680e-07" iyz="0" izz="3.840e-07"/></inertial>
    <collision><origin xyz="0 0 0.009"/><geometry><capsule radius="0.008" length="0.018"/></geometry></collision>
  </link>
  <joint name="MFJ1" type="revolute">
    <parent link="mfmiddle"/>
    <child link="mfdistal"/>
    <origin xyz="0 0 0.025"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
    <mimic joint="MFJ2" multiplier="1" offset="0"/>
  </joint>
  <link name="mftip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1.333e-09" ixy="0" ixz="0" iyy="1.333e-09" iyz="0" izz="2.000e-09"/></inertial>
  </link>
  <joint name="mftip" type="fixed">
    <parent link="mfdistal"/>
    <child link="mftip"/>
    <origin xyz="0 0 0.026"/>
  </joint>

  <!-- RF -->
  <link name="rfknuckle">
    <inertial><origin xyz="0 0 0"/><mass value="0.008"/><inertia ixx="1.947e-07" ixy="0" ixz="0" iyy="1.947e-07" iyz="0" izz="2.560e-07"/></inertial>
  </link>
  <joint name="RFJ4" type="revolute">
    <parent link="palm"/>
    <child link="rfknuckle"/>
    <origin xyz="-0.011 0 0.095"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.349" upper="0.349" effort="2" velocity="2"/>
  </joint>
  <link name="rfproximal">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.03"/><inertia ixx="5.812e-06" ixy="0" ixz="0" iyy="5.812e-06" iyz="0" izz="1.500e-06"/></inertial>
    <collision><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.01" length="0.045"/></geometry></collision>
  </link>
  <joint name="RFJ3" type="revolute">
    <parent link="rfknuckle"/>
    <child link="rfproximal"/>
    <origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.262" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="rfmiddle">
    <inertial><origin xyz="0 0 0.0125"/><mass value="0.017"/><inertia ixx="1.157e-06" ixy="0" ixz="0" iyy="1.157e-06" iyz="0" izz="5.440e-07"/></inertial>
    <collision><origin xyz="0 0 0.0125"/><geometry><capsule radius="0.008" length="0.025"/></geometry></collision>
  </link>
  <joint name="RFJ2" type="revolute">
    <parent link="rfproximal"/>
    <child link="rfmiddle"/>
    <origin xyz="0 0 0.045"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="rfdistal">
    <inertial><origin xyz="0 0 0.012"/><mass value="0.012"/><inertia ixx="7.680e-07" ixy="0" ixz="0" iyy="7.680e-07" iyz="0" izz="3.840e-07"/></inertial>
    <collision><origin xyz="0 0 0.009"/><geometry><capsule radius="0.008" length="0.018"/></geometry></collision>
  </link>
  <joint name="RFJ1" type="revolute">
    <parent link="rfmiddle"/>
    <child link="rfdistal"/>
    <origin xyz="0 0 0.025"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
    <mimic joint="RFJ2" multiplier="1" offset="0"/>
  </joint>
  <link name="rftip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1.333e-09" ixy="0" ixz="0" iyy="1.333e-09" iyz="0" izz="2.000e-09"/></inertial>
  </link>
  <joint name="rftip" type="fixed">
    <parent link="rfdistal"/>
    <child link="rftip"/>
    <origin xyz="0 0 0.026"/>
  </joint>

  <!-- LF metacarpal -->
  <link name="lfmetacarpal">
    <inertial><origin xyz="0 0 0.033"/><mass value="0.03"/><inertia ixx="1.164e-05" ixy="0" ixz="0" iyy="1.164e-05" iyz="0" izz="1.500e-06"/></inertial>
    <collision><origin xyz="0 0 0.035"/><geometry><box size="0.018 0.022 0.04"/></geometry></collision>
  </link>
  <joint name="LFJ5" type="revolute">
    <parent link="palm"/>
    <child link="lfmetacarpal"/>
    <origin xyz="-0.033 0 0.0207"/>
    <axis xyz="0.5736 0 0.8192"/>
    <limit lower="0" upper="0.785" effort="2" velocity="2"/>
  </joint>

  <!-- LF -->
  <link name="lfknuckle">
    <inertial><origin xyz="0 0 0"/><mass value="0.008"/><inertia ixx="1.947e-07" ixy="0" ixz="0" iyy="1.947e-07" iyz="0" izz="2.560e-07"/></inertial>
  </link>
  <joint name="LFJ4" type="revolute">
    <parent link="lfmetacarpal"/>
    <child link="lfknuckle"/>
    <origin xyz="0 0 0.0658"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.349" upper="0.349" effort="2" velocity="2"/>
  </joint>
  <link name="lfproximal">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.03"/><inertia ixx="5.812e-06" ixy="0" ixz="0" iyy="5.812e-06" iyz="0" izz="1.500e-06"/></inertial>
    <collision><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.01" length="0.045"/></geometry></collision>
  </link>
  <joint name="LFJ3" type="revolute">
    <parent link="lfknuckle"/>
    <child link="lfproximal"/>
    <origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.262" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="lfmiddle">
    <inertial><origin xyz="0 0 0.0125"/><mass value="0.017"/><inertia ixx="1.157e-06" ixy="0" ixz="0" iyy="1.157e-06" iyz="0" izz="5.440e-07"/></inertial>
    <collision><origin xyz="0 0 0.0125"/><geometry><capsule radius="0.008" length="0.025"/></geometry></collision>
  </link>
  <joint name="LFJ2" type="revolute">
    <parent link="lfproximal"/>
    <child link="lfmiddle"/>
    <origin xyz="0 0 0.045"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="lfdistal">
    <inertial><origin xyz="0 0 0.012"/><mass value="0.012"/><inertia ixx="7.680e-07" ixy="0" ixz="0" iyy="7.680e-07" iyz="0" izz="3.840e-07"/></inertial>
    <collision><origin xyz="0 0 0.009"/><geometry><capsule radius="0.008" length="0.018"/></geometry></collision>
  </link>
  <joint name="LFJ1" type="revolute">
    <parent link="lfmiddle"/>
    <child link="lfdistal"/>
    <origin xyz="0 0 0.025"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.571" effort="2" velocity="2"/>
    <mimic joint="LFJ2" multiplier="1" offset="0"/>
  </joint>
  <link name="lftip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1.333e-09" ixy="0" ixz="0" iyy="1.333e-09" iyz="0" izz="2.000e-09"/></inertial>
  </link>
  <joint name="lftip" type="fixed">
    <parent link="lfdistal"/>
    <child link="lftip"/>
    <origin xyz="0 0 0.026"/>
  </joint>

  <!-- TH -->
  <link name="thbase">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="3.333e-07" ixy="0" ixz="0" iyy="3.333e-07" iyz="0" izz="5.000e-07"/></inertial>
  </link>
  <joint name="THJ5" type="revolute">
    <parent link="palm"/>
    <child link="thbase"/>
    <origin xyz="0.034 -0.0086 0.029" rpy="0 0.785398163 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="2" velocity="2"/>
  </joint>
  <link name="thproximal">
    <inertial><origin xyz="0 0 0.019"/><mass value="0.04"/><inertia ixx="6.503e-06" ixy="0" ixz="0" iyy="6.503e-06" iyz="0" izz="3.380e-06"/></inertial>
    <collision><origin xyz="0 0 0.019"/><geometry><capsule radius="0.013" length="0.038"/></geometry></collision>
  </link>
  <joint name="THJ4" type="revolute">
    <parent link="thbase"/>
    <child link="thproximal"/>
    <origin xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.222" effort="2" velocity="2"/>
  </joint>
  <link name="thhub">
    <inertial><origin xyz="0 0 0"/><mass value="0.005"/><inertia ixx="1.667e-07" ixy="0" ixz="0" iyy="1.667e-07" iyz="0" izz="2.500e-07"/></inertial>
  </link>
  <joint name="THJ3" type="revolute">
    <parent link="thproximal"/>
    <child link="thhub"/>
    <origin xyz="0 0 0.038"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.209" upper="0.209" effort="2" velocity="2"/>
  </joint>
  <link name="thmiddle">
    <inertial><origin xyz="0 0 0.016"/><mass value="0.02"/><inertia ixx="2.312e-06" ixy="0" ixz="0" iyy="2.312e-06" iyz="0" izz="1.210e-06"/></inertial>
    <collision><origin xyz="0 0 0.016"/><geometry><capsule radius="0.011" length="0.032"/></geometry></collision>
  </link>
  <joint name="THJ2" type="revolute">
    <parent link="thhub"/>
    <child link="thmiddle"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.698" upper="0.698" effort="2" velocity="2"/>
  </joint>
  <link name="thdistal">
    <inertial><origin xyz="0 0 0.013"/><mass value="0.016"/><inertia ixx="1.225e-06" ixy="0" ixz="0" iyy="1.225e-06" iyz="0" izz="6.480e-07"/></inertial>
    <collision><origin xyz="0 0 0.00925"/><geometry><capsule radius="0.009" length="0.0185"/></geometry></collision>
  </link>
  <joint name="THJ1" type="revolute">
    <parent link="thmiddle"/>
    <child link="thdistal"/>
    <origin xyz="0 0 0.032" rpy="0 0 -1.57079633"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.262" upper="1.571" effort="2" velocity="2"/>
  </joint>
  <link name="thtip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1.333e-09" ixy="0" ixz="0" iyy="1.333e-09" iyz="0" izz="2.000e-09"/></inertial>
  </link>
  <joint name="thtip" type="fixed">
    <parent link="thdistal"/>
    <child link="thtip"/>
    <origin xyz="0 0 0.0275"/>
  </joint>
</robot>

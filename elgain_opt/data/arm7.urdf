<?xml version="1.0"?>
<!--
  elgain_arm7: a 7-joint serial arm written for elgain_opt (issue 8). It is not a model of any
  commercial robot and was not derived from a vendor file.

  Layout: an anthropomorphic S-R-S arm standing along +z of base_link (gravity along -z):
  roll a1 (z), pitch a2, roll a3, pitch a4, roll a5, pitch a6, flange roll a7 (continuous).
  Shoulder height 0.36 m, upper arm 0.42 m, forearm 0.40 m, wrist to flange 0.126 m - the
  proportions of a 7 kg payload class arm.

  Masses are plausible values for such an arm (aluminium links with their motors, 16.9 kg moving
  in total). Each link's inertia about its centre of mass was computed for this file as that of a
  solid cylinder of the link's mass along the link ("up") axis, radius r and length h:
  I_axial = m r^2 / 2, I_perp = m (3 r^2 + h^2) / 12, rounded to 6 decimals, with small products
  of inertia added on some links (as CAD exports have) keeping each tensor positive definite:

    link    m [kg]  r [m]  h [m]  up axis
    link1   3.5     0.060  0.20   z
    link2   3.5     0.060  0.20   y   (frame rotated by rpy, joint axis z: URDF "rpy style")
    link3   3.0     0.055  0.22   z
    link4   2.7     0.055  0.20   z
    link5   1.7     0.050  0.20   z
    link6   1.8     0.050  0.10   z
    link7   0.3     0.040  0.05   z
    flange  0.4     0.035  0.06   z   (tool adapter, fixed to link7: folded into it)

  tool0 is a massless frame (no inertial) at the tool centre point, fixed to flange.
  Effort limits (176, 176, 110, 110, 110, 40, 40 N m) and joint limits (+-170 deg rolls,
  +-120 deg pitches, a7 unlimited) are typical of this size of arm. Joints 2 and 3 use origin
  rpy rotations with axis z, the others rotate about a coordinate axis of their frame (a4 about
  -y), so both URDF conventions are exercised.
-->
<robot name="elgain_arm7">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0163" ixy="0" ixz="0" iyy="0.0163" iyz="0" izz="0.018"/>
    </inertial>
  </link>

  <joint name="a1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="176" velocity="1.71"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 -0.03 0.12" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.014817" ixy="0.0001" ixz="0" iyy="0.014817" iyz="0" izz="0.0063"/>
    </inertial>
  </link>

  <joint name="a2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.2025" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" effort="176" velocity="1.71"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.0003 0.059 0.042" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.014817" ixy="0" ixz="0" iyy="0.0063" iyz="0.0002" izz="0.014817"/>
    </inertial>
  </link>

  <joint name="a3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0.2045 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="110" velocity="1.75"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 0.03 0.13" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.014369" ixy="0" ixz="0" iyy="0.014369" iyz="-0.0002" izz="0.004537"/>
    </inertial>
  </link>

  <joint name="a4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0944" upper="2.0944" effort="110" velocity="2.27"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0 -0.034 0.067" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.011042" ixy="0" ixz="0" iyy="0.011042" iyz="0" izz="0.004084"/>
    </inertial>
  </link>

  <joint name="a5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" effort="110" velocity="2.44"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0.0001 0.021 0.076" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.006729" ixy="0" ixz="0.00005" iyy="0.006729" iyz="0" izz="0.002125"/>
    </inertial>
  </link>

  <joint name="a6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0944" upper="2.0944" effort="40" velocity="3.14"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0 0.0006 0.0004" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.002625" ixy="0" ixz="0" iyy="0.002625" iyz="0" izz="0.00225"/>
    </inertial>
  </link>

  <joint name="a7" type="continuous">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="40" velocity="3.14"/>
  </joint>
  <link name="link7">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000183" ixy="0" ixz="0" iyy="0.000183" iyz="0" izz="0.00024"/>
    </inertial>
  </link>

  <joint name="flange_joint" type="fixed">
    <parent link="link7"/>
    <child link="flange"/>
    <origin xyz="0 0 0.045" rpy="0 0 0.7853981633974483"/>
  </joint>
  <link name="flange">
    <inertial>
      <origin xyz="0.01 0 0.03" rpy="0 0.1 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000243" ixy="0.00001" ixz="0" iyy="0.000243" iyz="0" izz="0.000245"/>
    </inertial>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>

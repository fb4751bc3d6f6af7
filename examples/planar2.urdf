<?xml version="1.0"?>
<!--
  planar2: a 2-link arm in the vertical x-z plane, written for elgain_opt (issue 8) to equal

      elgain_opt.model.robots.planar_arm(masses=[3.0, 1.5], lengths=[1.0, 0.8])

  i.e. uniform rods: centres of mass at half length (0.5 m, 0.4 m), inertias about the centre of
  mass m l^2 / 12 about the joint axis (0.25 and 0.08 kg m^2), no rotor inertia, gravity 9.81
  along -z. planar_arm measures angles from the downward vertical, so at q = 0 both links hang
  along -z; both joints turn about +y, which swings the links in the x-z plane. The joint-axis
  inertia iyy is the only one that enters; ixx = iyy and a small izz (rods of radius 0.02 m) keep
  the tensors positive definite. Every number is a short decimal, so the model read from this
  file is exactly (in rationals) the planar_arm model; tests/test_urdf.py checks it.
-->
<robot name="planar2">
  <link name="base"/>

  <joint name="shoulder" type="continuous">
    <parent link="base"/>
    <child link="upper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="120" velocity="3"/>
  </joint>
  <link name="upper">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.25" ixy="0" ixz="0" iyy="0.25" iyz="0" izz="0.0006"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="fore"/>
    <origin xyz="0 0 -1.0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="60" velocity="3"/>
  </joint>
  <link name="fore">
    <inertial>
      <origin xyz="0 0 -0.4" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.08" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
</robot>

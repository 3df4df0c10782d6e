<?xml version="1.0"?>
<!-- The planar two-link arm of adaptive_contact.robots.PlanarTwoLink with its defaults:
     links of 0.3 m and 0.2 m along x, uniform rods of 0.8 kg and 0.6 kg, joints about z.
     Used with gravity_world = [0, -9.81, 0] and axes = [0, 1] (the x-y plane). -->
<robot name="planar_2link">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.006"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.1 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="20" velocity="10"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="20" velocity="10"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0.2 0 0"/>
  </joint>
</robot>

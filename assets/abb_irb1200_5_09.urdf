<?xml version="1.0"?>
<!--
  ABB IRB 1200-5/0.9 carrying an Intel RealSense L515, written for gradient-nbv-rs.

  Kinematics follow ABB's published dimensions of the IRB 1200-5/0.9 (product specification
  3HAC046982): joint 1 at 0.3991 m above the base, joint 2 on joint 1's axis, joint 3 0.448 m
  above joint 2, joint 4 0.042 m above joint 3, joint 5 0.451 m along x from joint 4, joint 6
  0.082 m along x from joint 5; axes z, y, y, x, y, x. Joint velocity limits are the datasheet's
  axis speeds (288, 240, 300, 400, 405, 600 deg/s). Geometry is primitive (boxes, cylinders),
  sized like the real links, and is used both for visuals and for collision checks.
  The base stands on a 0.385 m pedestal; tool0 is the flange frame (z out of the flange); the
  camera sits on a 10 mm mount plate and camera_optical_frame is its optical frame (z forward,
  x right, y down), the frame the simulated RGB-D images are rendered from.
-->
<robot name="abb_irb1200_5_09">
  <link name="pedestal">
    <visual><origin xyz="0 0 0.1925"/><geometry><box size="0.30 0.30 0.385"/></geometry></visual>
    <collision><origin xyz="0 0 0.1925"/><geometry><box size="0.30 0.30 0.385"/></geometry></collision>
  </link>
  <link name="base_link">
    <visual><origin xyz="0 0 0.09"/><geometry><cylinder radius="0.105" length="0.18"/></geometry></visual>
    <collision><origin xyz="0 0 0.09"/><geometry><cylinder radius="0.105" length="0.18"/></geometry></collision>
  </link>
  <link name="link_1">
    <visual><origin xyz="0 0 -0.085"/><geometry><box size="0.18 0.20 0.21"/></geometry></visual>
    <collision><origin xyz="0 0 -0.085"/><geometry><box size="0.18 0.20 0.21"/></geometry></collision>
  </link>
  <link name="link_2">
    <visual><origin xyz="0 0 0.19"/><geometry><box size="0.08 0.11 0.34"/></geometry></visual>
    <collision><origin xyz="0 0 0.19"/><geometry><box size="0.08 0.11 0.34"/></geometry></collision>
  </link>
  <link name="link_3">
    <visual><origin xyz="0.01 0 0.02"/><geometry><box size="0.13 0.12 0.11"/></geometry></visual>
    <collision><origin xyz="0.01 0 0.02"/><geometry><box size="0.13 0.12 0.11"/></geometry></collision>
  </link>
  <link name="link_4">
    <visual><origin xyz="0.255 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.045" length="0.23"/></geometry></visual>
    <collision><origin xyz="0.255 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.045" length="0.23"/></geometry></collision>
  </link>
  <link name="link_5">
    <visual><origin xyz="0 0 0"/><geometry><box size="0.075 0.07 0.075"/></geometry></visual>
    <collision><origin xyz="0 0 0"/><geometry><box size="0.075 0.07 0.075"/></geometry></collision>
  </link>
  <link name="link_6">
    <visual><origin xyz="-0.007 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.032" length="0.014"/></geometry></visual>
    <collision><origin xyz="-0.007 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.032" length="0.014"/></geometry></collision>
  </link>
  <link name="tool0"/>
  <link name="camera_link">
    <visual><origin xyz="0 0 0.013"/><geometry><box size="0.061 0.061 0.026"/></geometry></visual>
    <collision><origin xyz="0 0 0.013"/><geometry><box size="0.061 0.061 0.026"/></geometry></collision>
  </link>
  <link name="camera_optical_frame"/>

  <joint name="pedestal_to_base" type="fixed">
    <origin xyz="0 0 0.385"/><parent link="pedestal"/><child link="base_link"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <origin xyz="0 0 0.3991"/><parent link="base_link"/><child link="link_1"/><axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="100" velocity="5.027"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <origin xyz="0 0 0"/><parent link="link_1"/><child link="link_2"/><axis xyz="0 1 0"/>
    <limit lower="-1.745" upper="2.269" effort="100" velocity="4.189"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <origin xyz="0 0 0.448"/><parent link="link_2"/><child link="link_3"/><axis xyz="0 1 0"/>
    <limit lower="-3.491" upper="1.222" effort="100" velocity="5.236"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <origin xyz="0 0 0.042"/><parent link="link_3"/><child link="link_4"/><axis xyz="1 0 0"/>
    <limit lower="-4.712" upper="4.712" effort="100" velocity="6.981"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <origin xyz="0.451 0 0"/><parent link="link_4"/><child link="link_5"/><axis xyz="0 1 0"/>
    <limit lower="-2.269" upper="2.269" effort="100" velocity="7.069"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <origin xyz="0.082 0 0"/><parent link="link_5"/><child link="link_6"/><axis xyz="1 0 0"/>
    <limit lower="-6.283" upper="6.283" effort="100" velocity="10.472"/>
  </joint>
  <joint name="joint_6-tool0" type="fixed">
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/><parent link="link_6"/><child link="tool0"/>
  </joint>
  <joint name="tool0_to_camera" type="fixed">
    <origin xyz="0 0 0.010"/><parent link="tool0"/><child link="camera_link"/>
  </joint>
  <joint name="camera_optical_joint" type="fixed">
    <origin xyz="0 0 0.026"/><parent link="camera_link"/><child link="camera_optical_frame"/>
  </joint>
</robot>

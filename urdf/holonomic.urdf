<?xml version="1.0"?>
<!-- Planar holonomic base: world -> x (prismatic) -> y (prismatic) -> yaw (revolute) -> base.
     Loaded with useFixedBase=True; the "world" link is the fixed root. -->
<robot name="holonomic">
  <link name="world">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
  </link>

  <link name="x_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
  </link>

  <link name="y_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
  </link>

  <!-- base: solid cylinder r=0.25 m, h=0.2 m, m=10 kg
       ixx=iyy=m(3r^2+h^2)/12=0.1896, izz=m r^2/2=0.3125 -->
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.1896" ixy="0" ixz="0" iyy="0.1896" iyz="0" izz="0.3125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.25" length="0.2"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.25" length="0.2"/></geometry>
    </collision>
  </link>

  <!-- effort 5000 N: 10.3 kg reaches 6 m/s within one 0.05 s substep (needs ~1240 N). -->
  <joint name="x_joint" type="prismatic">
    <parent link="world"/>
    <child link="x_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="5000" velocity="10"/>
  </joint>

  <joint name="y_joint" type="prismatic">
    <parent link="x_link"/>
    <child link="y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="5000" velocity="10"/>
  </joint>

  <joint name="yaw_joint" type="continuous">
    <parent link="y_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="1000" velocity="20"/>
  </joint>
</robot>

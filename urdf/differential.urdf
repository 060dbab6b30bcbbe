<?xml version="1.0"?>
<!-- Differential-drive robot. Base link "chassis" origin is the midpoint of the wheel
     axle (the unicycle reference point; rest height above ground = wheel radius). Wheels: continuous joints about y,
     cylinder collision. Caster: low-friction sphere on a fixed joint (friction set in code). -->
<robot name="differential">
  <!-- chassis box 0.40 x 0.30 x 0.10 m centred 0.1 m behind the axle, 6 kg; COM 0.08 m
       behind and 0.04 m below the axle (low battery mass: ~68 % of the weight on the wheels and
       no forward tip-over under friction-limited braking, g*0.08/0.06 > mu*g):
       ixx=m(y^2+z^2)/12=0.05, iyy=m(x^2+z^2)/12=0.085, izz=m(x^2+y^2)/12=0.125 -->
  <link name="chassis">
    <inertial>
      <origin xyz="-0.08 0 -0.04" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.085" iyz="0" izz="0.125"/>
    </inertial>
    <visual>
      <origin xyz="-0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.4 0.3 0.1"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.4 0.3 0.1"/></geometry>
    </collision>
  </link>

  <!-- wheels: solid cylinder r=0.1 m, width 0.04 m, 0.3 kg, axis along y:
       ixx=izz=m(3r^2+h^2)/12=0.00079, iyy=m r^2/2=0.0015 (collision/visual rolled so the cylinder axis is y) -->
  <link name="left_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00079" ixy="0" ixz="0" iyy="0.0015" iyz="0" izz="0.00079"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>

  <link name="right_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00079" ixy="0" ixz="0" iyy="0.0015" iyz="0" izz="0.00079"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>

  <!-- caster: sphere r=0.05 m, 0.2 kg, I=2/5 m r^2=0.0002 -->
  <link name="caster">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>

  <!-- wheel torque 3 N m (30 N at the rim: just above the friction-limited traction of ~23 N
       per wheel, so the wheels can slip; larger torques kick the chassis into wheelies when
       the speed command reverses);
       50 rad/s = 5 m/s at r=0.1 m (limit set to 60 rad/s). -->
  <joint name="left_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="3" velocity="60"/>
  </joint>

  <joint name="right_wheel_joint" type="continuous">
    <parent link="chassis"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.2 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="3" velocity="60"/>
  </joint>

  <joint name="caster_joint" type="fixed">
    <parent link="chassis"/>
    <child link="caster"/>
    <origin xyz="-0.25 0 -0.05" rpy="0 0 0"/>
  </joint>
</robot>

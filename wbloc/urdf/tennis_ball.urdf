<?xml version="1.0"?>
<!-- A tennis ball: radius 0.0335 m, 57 g (ITF). wbloc builds the ball from
     the scenario's radius and mass; this file is for viewing it elsewhere. -->
<robot name="tennis_ball">
  <link name="ball">
    <inertial>
      <mass value="0.057"/>
      <!-- hollow-ish sphere: 2/3 m r^2 -->
      <inertia ixx="4.26e-5" ixy="0" ixz="0" iyy="4.26e-5" iyz="0" izz="4.26e-5"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.0335"/></geometry>
      <material name="felt"><color rgba="0.8 0.9 0.2 1"/></material>
    </visual>
    <collision>
      <geometry><sphere radius="0.0335"/></geometry>
    </collision>
  </link>
</robot>

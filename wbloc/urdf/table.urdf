<?xml version="1.0"?>
<!-- A table: a 60 x 80 cm top, 3 cm thick, whose surface is 20 cm above the floor, on four 4 cm legs.
     The model's frame is on the floor under the top's centre. Collision shapes only: wbloc reads them
     (wbloc.models.urdf_shapes) for the physics, the robot's knowledge of its scene and the heat field. -->
<robot name="table">
  <link name="top">
    <collision>
      <origin xyz="0 0 0.185" rpy="0 0 0"/>
      <geometry><box size="0.60 0.80 0.03"/></geometry>
    </collision>
  </link>
  <link name="legs">
    <collision>
      <origin xyz="0.27 0.37 0.085"/>
      <geometry><box size="0.04 0.04 0.17"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.27 -0.37 0.085"/>
      <geometry><box size="0.04 0.04 0.17"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.27 0.37 0.085"/>
      <geometry><box size="0.04 0.04 0.17"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.27 -0.37 0.085"/>
      <geometry><box size="0.04 0.04 0.17"/></geometry>
    </collision>
  </link>
  <joint name="top_to_legs" type="fixed">
    <parent link="top"/>
    <child link="legs"/>
  </joint>
</robot>

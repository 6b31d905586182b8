<?xml version="1.0"?>
<!-- An arch over a tunnel: 20 cm wide, 14 cm tall, 10 cm deep, its posts and lintel 3 cm thick (meshes/arch.obj,
     written by tools/make_meshes.py). The model's frame is at the arch's corner on the floor: the mesh's own
     origin. Collision geometry only: wbloc reads it (wbloc.models.urdf_shapes). -->
<robot name="arch">
  <link name="arch">
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/arch.obj" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>

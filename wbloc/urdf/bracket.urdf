<?xml version="1.0"?>
<!-- An angle bracket on its L-shaped foot, 12 x 9 x 8 cm (meshes/bracket.obj, written by tools/make_meshes.py):
     the hidden object of scenarios/parts.toml as a model file ([object] urdf = "../urdf/bracket.urdf"). As an
     object's model it holds one collision shape; the object's frame is its centre, its pose drawn per trial. -->
<robot name="bracket">
  <link name="bracket">
    <collision>
      <geometry><mesh filename="meshes/bracket.obj" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>

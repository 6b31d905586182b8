<?xml version="1.0"?>
<!-- A box of 8 x 6 x 10 cm: the hidden object of scenarios/shelf.toml as a model file
     ([object] urdf = "../urdf/box.urdf"). As an object's model it holds one collision shape; the object's
     frame is its centre, its pose drawn per trial. -->
<robot name="box">
  <link name="box">
    <collision>
      <geometry><box size="0.08 0.06 0.10"/></geometry>
    </collision>
  </link>
</robot>

<?xml version="1.0"?>
<!-- A can, 7 cm across and 12 cm tall: the hidden object of scenarios/table.toml as a model file
     ([object] urdf = "../urdf/can.urdf"). As an object's model it holds one collision shape; the object's
     frame is its centre, its pose drawn per trial. -->
<robot name="can">
  <link name="can">
    <collision>
      <geometry><cylinder radius="0.035" length="0.12"/></geometry>
    </collision>
  </link>
</robot>

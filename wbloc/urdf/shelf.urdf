<?xml version="1.0"?>
<!-- A shelf open towards -x: two 40 x 70 cm boards, 2 cm thick, whose surfaces are 12 and 42 cm above the
     floor, between two side panels and a back panel 62 cm high. The model's frame is on the floor under the
     boards' centre. Collision shapes only (wbloc.models.urdf_shapes). -->
<robot name="shelf">
  <link name="frame">
    <collision>
      <origin xyz="0 0.36 0.31"/>
      <geometry><box size="0.40 0.02 0.62"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.36 0.31"/>
      <geometry><box size="0.40 0.02 0.62"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.21 0 0.31"/>
      <geometry><box size="0.02 0.74 0.62"/></geometry>
    </collision>
  </link>
  <link name="lower_board">
    <collision>
      <geometry><box size="0.40 0.70 0.02"/></geometry>
    </collision>
  </link>
  <link name="upper_board">
    <collision>
      <geometry><box size="0.40 0.70 0.02"/></geometry>
    </collision>
  </link>
  <joint name="lower" type="fixed">
    <parent link="frame"/>
    <child link="lower_board"/>
    <origin xyz="0 0 0.11"/>
  </joint>
  <joint name="upper" type="fixed">
    <parent link="frame"/>
    <child link="upper_board"/>
    <origin xyz="0 0 0.41"/>
  </joint>
</robot>

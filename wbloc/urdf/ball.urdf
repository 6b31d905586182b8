<?xml version="1.0"?>
<!-- A tennis ball, 6.7 cm across: the hidden ball of the default scenario as a model file
     ([ball] urdf = "../urdf/ball.urdf"; its radius is the ball's). -->
<robot name="ball">
  <link name="ball">
    <collision>
      <geometry><sphere radius="0.0335"/></geometry>
    </collision>
  </link>
</robot>

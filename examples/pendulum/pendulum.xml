<!-- A torque-driven pendulum: a light rod on a hinge and a tip mass (the "tip" body).
     The scene file makes the tip mass and the hinge damping unknown. -->
<mujoco model="pendulum">
  <option timestep="0.01" integrator="Euler"/>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="rod" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.01" mass="0.05"/>
      <body name="tip" pos="0 0 -0.5">
        <geom name="tip" type="sphere" size="0.04" mass="1"/>
        <site name="tip" size="0.01"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" ctrlrange="-3 3"/>
  </actuator>
  <sensor>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <jointvel name="hinge_vel" joint="hinge"/>
  </sensor>
</mujoco>

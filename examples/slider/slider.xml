<!-- A box pushed along the floor by a horizontal force, between two walls.
     The box slides in x and rests on the floor (z), so the floor contact carries its weight
     and friction opposes the push. Contacts combine the two geoms' friction by their maximum:
     the floor's is below the box's whole range, so the box geom's friction is the pair's. -->
<mujoco model="slider">
  <option timestep="0.01" cone="pyramidal" iterations="8" ls_iterations="8"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" friction="0.01 0.005 0.0001"/>
    <geom name="wall_front" type="box" pos="0.6 0 0.1" size="0.02 0.5 0.1" friction="0.01 0.005 0.0001"/>
    <geom name="wall_back" type="box" pos="-0.6 0 0.1" size="0.02 0.5 0.1" friction="0.01 0.005 0.0001"/>
    <body name="box" pos="0 0 0.05">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom name="box" type="box" size="0.05 0.05 0.05" mass="1" friction="0.2 0.005 0.0001"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="x" ctrlrange="-6 6"/>
  </actuator>
</mujoco>

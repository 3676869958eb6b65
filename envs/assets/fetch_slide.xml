<!--
  FetchSlide for domcur-jax (envs/fetch_slide.py documents every choice).

  Written for this project: a table, a puck and a free-floating two-finger gripper
  that a mocap body drags around through a weld constraint, after the layout of
  Gym's Fetch tasks. The Fetch arm is left out; the mocap stands in for it.

  Frame: z up, the table top is the plane z = 0, "ahead" is +x, the gripper's home
  is above the origin. Units: metres, kilograms, seconds.

  Collision filter (contype / conaffinity bits):
    table plane  1 / 0   collides with anything whose conaffinity has bit 1
    puck         2 / 5   table and fingers
    fingers      4 / 3   table and puck, not each other
    palm, visuals 0 / 0  nothing
  The table and puck friction values below are placeholders: the environment writes
  the domain parameter xi into the sliding friction of both (MuJoCo takes the max of
  the two geoms, so the puck-table pair then slides with exactly xi).

  The time step is overwritten from the environment's dt / substeps.
-->
<mujoco model="domcur_fetch_slide">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.008" iterations="8" ls_iterations="8" cone="pyramidal" integrator="Euler">
    <flag warmstart="enable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="table_mat" rgba="0.55 0.45 0.35 1"/>
    <material name="puck_mat" rgba="0.8 0.2 0.2 1"/>
    <material name="gripper_mat" rgba="0.3 0.3 0.35 1"/>
    <material name="finger_mat" rgba="0.6 0.6 0.65 1"/>
    <material name="floor_mat" rgba="0.2 0.25 0.3 1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.4 0 2.0" dir="0 0 -1" directional="true"/>
    <camera name="overview" pos="-0.9 0 0.8" xyaxes="0 -1 0 0.6 0 0.8"/>

    <!-- Visual floor and table body; they take part in no collision. -->
    <geom name="floor" type="plane" pos="0 0 -0.4" size="3 3 0.1" material="floor_mat"
          contype="0" conaffinity="0"/>
    <geom name="table_body" type="box" pos="0.4 0 -0.2" size="1.0 0.8 0.2" material="table_mat"
          contype="0" conaffinity="0"/>
    <!-- The table's collision surface: its top, a plane (MJX has no cylinder-box collider). -->
    <geom name="table" type="plane" pos="0.4 0 0" size="1.0 0.8 0.05" material="table_mat"
          contype="1" conaffinity="0" condim="3" friction="0.25 0.005 0.0001"/>

    <!-- Goal marker (visual only); the environment keeps the goal in its state. -->
    <site name="goal" type="cylinder" pos="0.4 0 0.001" size="0.025 0.001" rgba="0.2 0.8 0.2 0.5"/>

    <!-- Mocap target the gripper is welded to. -->
    <body name="target" mocap="true" pos="0 0 0.04">
      <site name="target" type="sphere" size="0.006" rgba="0.9 0.9 0.1 0.5"/>
    </body>

    <!-- Free-floating gripper. Its origin lies between the fingers, half-way up them.
         Gravity is compensated (gravcomp), as the arm's controller would. -->
    <body name="gripper" pos="0 0 0.04" gravcomp="1">
      <freejoint name="gripper"/>
      <geom name="palm" type="box" pos="0 0 0.045" size="0.02 0.07 0.01" mass="0.4"
            material="gripper_mat" contype="0" conaffinity="0"/>
      <site name="grip" type="sphere" size="0.004" rgba="1 1 1 1"/>
      <body name="left_finger" pos="0 0.012 0" gravcomp="1">
        <joint name="left_finger" type="slide" axis="0 1 0" range="0 0.04" damping="6"/>
        <geom name="left_finger" type="capsule" fromto="0 0 -0.025 0 0 0.035" size="0.01"
              mass="0.05" material="finger_mat" contype="4" conaffinity="3" condim="3"
              friction="1 0.005 0.0001"/>
      </body>
      <body name="right_finger" pos="0 -0.012 0" gravcomp="1">
        <joint name="right_finger" type="slide" axis="0 -1 0" range="0 0.04" damping="6"/>
        <geom name="right_finger" type="capsule" fromto="0 0 -0.025 0 0 0.035" size="0.01"
              mass="0.05" material="finger_mat" contype="4" conaffinity="3" condim="3"
              friction="1 0.005 0.0001"/>
      </body>
    </body>

    <!-- The puck: cylinder of radius 0.025 m and half-height 0.02 m, 2 kg as in Gym. -->
    <body name="puck" pos="0.1 0 0.02">
      <freejoint name="puck"/>
      <geom name="puck" type="cylinder" size="0.025 0.02" mass="2" material="puck_mat"
            contype="2" conaffinity="5" condim="3" friction="0.25 0.005 0.0001"/>
    </body>
  </worldbody>

  <equality>
    <weld name="grasp" body1="target" body2="gripper" solref="0.02 1"/>
  </equality>

  <actuator>
    <position name="left_finger" joint="left_finger" kp="200" ctrlrange="0 0.04"/>
    <position name="right_finger" joint="right_finger" kp="200" ctrlrange="0 0.04"/>
  </actuator>
</mujoco>

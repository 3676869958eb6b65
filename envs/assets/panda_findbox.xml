<!--
  PandaFindBox: a Franka Emika Panda (7-DoF), a table and a heavy box, for MJX.

  Written for domcur-jax from the kinematics Franka publishes (modified / Craig DH,
  rows i = 1..7, F = flange):

       i    a_{i-1} [m]   d_i [m]   alpha_{i-1}
       1    0             0.333     0
       2    0             0         -pi/2
       3    0             0.316     +pi/2
       4    0.0825        0         +pi/2
       5   -0.0825        0.384     -pi/2
       6    0             0         +pi/2
       7    0.088         0         +pi/2
       F    0             0.107     0

  A modified-DH link transform is RotX(alpha) TransX(a) TransZ(d) RotZ(theta), so body i
  sits at pos = RotX(alpha) (a, 0, d) = (a, -d sin(alpha), d cos(alpha)) in its parent's
  frame, with quat = RotX(alpha) and its hinge on the local z axis. quat "c s 0 0" below is
  (cos(alpha/2), sin(alpha/2), 0, 0) with c = 0.7071068.

  Joint position limits, torque limits (actuator ctrlrange) are Franka's published values;
  velocity limits (2.175 / 2.61 rad/s) are enforced by the controller in panda_findbox.py.
  Link masses are the published identified masses (Gaz et al., RA-L 2019, as distributed
  with franka_description); each link's mass is spread over its own capsules, so the
  centre of mass and inertia come from this geometry, not from the identified tensors.
  The hand mass (0.73 kg) is Franka's. Reflected motor inertia (armature) is not published:
  0.1 kg m^2 per joint is an assumption.

  Geometry is capsules only (no meshes), sized by eye to the real links. Collision classes:
    robot        (contype 1, conaffinity 0): touches box and table, never itself;
    table, box   (contype 2, conaffinity 1): touch the robot only.
  Links 0-2 and the upper-arm tube of link 3 cannot reach the box or the table from their
  joint ranges, so they carry mass but do not collide (fewer MJX collision pairs). Nor can
  the elbow geoms link3_elbow and link4_joint: envs/panda_findbox.py clears the collision
  bits of every robot geom not in its colliding_geoms (by default those two).

  The timestep and solver iterations are set by envs/panda_findbox.py from its
  configuration; the values here are only defaults.
-->
<mujoco model="panda_findbox">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>

  <option timestep="0.005" integrator="Euler" cone="pyramidal" jacobian="dense"
          iterations="3" ls_iterations="4">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <joint type="hinge" axis="0 0 1" limited="true" armature="0.1" damping="0" solreflimit="0.01 1"/>
    <geom type="capsule" condim="3" friction="1 0.005 0.0001"/>
    <motor ctrllimited="true"/>
    <default class="robot">
      <geom contype="1" conaffinity="0" rgba="0.92 0.92 0.95 1"/>
    </default>
    <default class="inert">
      <geom contype="0" conaffinity="0" rgba="0.85 0.85 0.9 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 0 2.0" dir="0 0 -1"/>
    <!-- Table top at z = 0 (collides as an infinite plane; size is only for drawing). -->
    <geom name="table" type="plane" size="1.2 1.2 0.05" contype="2" conaffinity="1"
          rgba="0.55 0.42 0.3 1"/>

    <!-- Panda base, bolted to the table at the origin. -->
    <body name="link0">
      <geom class="inert" fromto="-0.04 0 0.06 0 0 0.06" size="0.075"/>
      <geom class="inert" fromto="0 0 0.06 0 0 0.13" size="0.07"/>

      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom class="inert" fromto="0 0 -0.19 0 0 -0.05" size="0.065" mass="4.970684"/>

        <body name="link2" quat="0.7071068 -0.7071068 0 0">
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom class="inert" fromto="0 0 -0.06 0 0 0.06" size="0.06" mass="0.323463"/>
          <geom class="inert" fromto="0 0 0 0 -0.15 0" size="0.06" mass="0.323463"/>

          <body name="link3" pos="0 -0.316 0" quat="0.7071068 0.7071068 0 0">
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom class="inert" fromto="0 0 -0.15 0 0 -0.04" size="0.06" mass="2.228604"/>
            <geom name="link3_elbow" class="robot" fromto="0 0 0 0.0825 0 0" size="0.055"
                  mass="1.0"/>

            <body name="link4" pos="0.0825 0 0" quat="0.7071068 0.7071068 0 0">
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_joint" class="robot" fromto="0 0 -0.055 0 0 0.055" size="0.055"
                    mass="1.7939475"/>
              <geom name="link4_arm" class="robot" fromto="0 0 0 -0.0825 0.12 0" size="0.055"
                    mass="1.7939475"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071068 -0.7071068 0 0">
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_forearm" class="robot" fromto="0 0 -0.26 0 0 -0.07"
                      size="0.055" mass="1.225946"/>

                <body name="link6" quat="0.7071068 0.7071068 0 0">
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_wrist" class="robot" fromto="0 0 0 0.088 0 0" size="0.055"
                        mass="1.666555"/>

                  <body name="link7" pos="0.088 0 0" quat="0.7071068 0.7071068 0 0">
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_flange" class="robot" fromto="0 0 -0.01 0 0 0.06"
                          size="0.045" mass="0.735522"/>

                    <!-- Franka Hand at the flange (0.107 m), turned -45 deg about z; fingers
                         closed. The site is the tool centre point, 0.1034 m below the flange. -->
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <geom name="hand_palm" class="robot" fromto="0 -0.075 0.035 0 0.075 0.035"
                            size="0.03" mass="0.7"/>
                      <geom name="hand_fingers" class="robot" fromto="0 -0.03 0.085 0 0.03 0.085"
                            size="0.02" mass="0.03"/>
                      <site name="ee" pos="0 0 0.1034" size="0.01"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- The 0.2 m cube whose (x, y) is the hidden domain parameter, resting on the table.
         A mocap body: infinitely heavy (the arm cannot move it), placed by the environment
         through mjx.Data.mocap_pos at reset. It touches only the robot. -->
    <body name="box" pos="0.6 0 0.1" mocap="true">
      <geom name="box" type="box" size="0.1 0.1 0.1" contype="2" conaffinity="1"
            rgba="0.2 0.45 0.8 1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="joint1" joint="joint1" ctrlrange="-87 87"/>
    <motor name="joint2" joint="joint2" ctrlrange="-87 87"/>
    <motor name="joint3" joint="joint3" ctrlrange="-87 87"/>
    <motor name="joint4" joint="joint4" ctrlrange="-87 87"/>
    <motor name="joint5" joint="joint5" ctrlrange="-12 12"/>
    <motor name="joint6" joint="joint6" ctrlrange="-12 12"/>
    <motor name="joint7" joint="joint7" ctrlrange="-12 12"/>
  </actuator>
</mujoco>

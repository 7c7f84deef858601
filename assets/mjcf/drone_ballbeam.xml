<!--
  Drone ball-balancing: a beam hinged at its pivot end, a ball rolling along it, and a
  Hummingbird quadrotor holding the beam's tip up by a rope (a spatial tendon with a
  one-sided length limit, so it can go slack). Defaults: docs/task.md (physics defaults);
  ballbeam_mjx/model.py edits the compiled MjModel for any override, never this file.

  Conventions: the beam lies along +x from the pivot at (0, 0, 1). The hinge axis is -y,
  so a positive beam angle theta raises the tip, and the ball then rolls back toward the
  pivot (e'' = -(5/7) g sin(theta)). The ball's slide coordinate is p_b, its distance from
  the pivot. Contacts are disabled: the ball's rolling constraint is modelled by the slide
  joint's armature (2/5 m, effective mass 7/5 m), the rope by the tendon limit.
-->
<mujoco model="drone_ballbeam">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005555555555555556" gravity="0 0 -9.81" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <!-- Rendering only (ballbeam_mjx/render.py): offscreen buffer up to 1280x720, a sky,
       a small shadow map (software GL on a CPU draws a 4096 one at a few frames a second) -->
  <visual>
    <global offwidth="1280" offheight="720"/>
    <quality shadowsize="1024"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.9 0.93 1" rgb2="0.5 0.6 0.75"
             width="64" height="64"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0"/>
  </default>

  <worldbody>
    <light pos="0.5 -1 3" dir="0 0.3 -1"/>
    <!-- Cameras (rendering only; ballbeam_mjx/render.py): the whole system from the side -->
    <camera name="side" pos="0.55 -1.15 1.3" xyaxes="1 0 0 0 0.087 0.996" fovy="45"/>
    <geom name="floor" type="plane" size="2 2 0.01" rgba="0.9 0.9 0.9 1"/>
    <geom name="pivot_post" type="cylinder" fromto="0 0 0 0 0 0.99" size="0.01" rgba="0.3 0.3 0.3 1" mass="0"/>

    <body name="beam" pos="0 0 1">
      <joint name="beam_hinge" type="hinge" axis="0 -1 0"/>
      <geom name="beam_geom" type="box" size="0.5 0.02 0.005" pos="0.5 0 0" mass="0.2" rgba="0.6 0.4 0.2 1"/>
      <site name="beam_tip" pos="1 0 0" size="0.008"/>
      <body name="ball" pos="0 0 0.025">
        <joint name="ball_slide" type="slide" axis="1 0 0" armature="0.02"/>
        <geom name="ball_geom" type="sphere" size="0.02" mass="0.05" rgba="0.8 0.1 0.1 1"/>
        <!-- follows the ball (its position, not the beam's tilt) -->
        <camera name="track" mode="trackcom" pos="0 -0.45 0.08" xyaxes="1 0 0 0 0.17 1" fovy="45"/>
      </body>
    </body>

    <body name="drone" pos="1 0 1.52">
      <freejoint name="drone_free"/>
      <inertial pos="0 0 0" mass="0.716" diaginertia="0.007 0.007 0.012"/>
      <geom name="drone_hub" type="box" size="0.04 0.04 0.015" mass="0" rgba="0.2 0.2 0.7 1"/>
      <geom name="drone_arm_x" type="capsule" fromto="-0.17 0 0 0.17 0 0" size="0.006" mass="0" rgba="0.2 0.2 0.2 1"/>
      <geom name="drone_arm_y" type="capsule" fromto="0 -0.17 0 0 0.17 0" size="0.006" mass="0" rgba="0.2 0.2 0.2 1"/>
      <site name="rope_anchor" pos="0 0 -0.02" size="0.006"/>
      <!-- "+" layout; rotors 0 and 2 spin one way, 1 and 3 the other (yaw moment sign in gear) -->
      <site name="rotor0" pos="0.17 0 0" size="0.03 0.003" type="cylinder"/>
      <site name="rotor1" pos="0 0.17 0" size="0.03 0.003" type="cylinder"/>
      <site name="rotor2" pos="-0.17 0 0" size="0.03 0.003" type="cylinder"/>
      <site name="rotor3" pos="0 -0.17 0" size="0.03 0.003" type="cylinder"/>
    </body>
  </worldbody>

  <tendon>
    <spatial name="rope" limited="true" range="0 0.5" width="0.002" rgba="0.1 0.1 0.1 1"
             solreflimit="0.02 1" solimplimit="0.999 0.9999 0.001">
      <site site="rope_anchor"/>
      <site site="beam_tip"/>
    </spatial>
  </tendon>

  <actuator>
    <!-- ctrl = rotor thrust in N; gear[5] = yaw moment per newton of thrust (0.016 m) -->
    <general name="rotor0" site="rotor0" gear="0 0 1 0 0 -0.016" ctrlrange="0 6.0"/>
    <general name="rotor1" site="rotor1" gear="0 0 1 0 0 0.016" ctrlrange="0 6.0"/>
    <general name="rotor2" site="rotor2" gear="0 0 1 0 0 -0.016" ctrlrange="0 6.0"/>
    <general name="rotor3" site="rotor3" gear="0 0 1 0 0 0.016" ctrlrange="0 6.0"/>
  </actuator>
</mujoco>

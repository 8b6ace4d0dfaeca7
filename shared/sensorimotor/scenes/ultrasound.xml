<!-- Robotic ultrasound: a 6-DOF arm presses a linear probe on a soft tissue block.

  The arm is a gantry (three slides) with a spherical wrist (yaw, pitch, roll).  A
  force/torque sensor sits at the flange, between the wrist and the probe.  The tissue's
  surface rides on a linear spring, so the normal force grows with the indentation as
  Hooke's law says.  The inclusion inside the tissue is what the ultrasound sensor images; the
  camera "view" sees the tissue surface and the probe.
-->
<mujoco model="ultrasound">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <default class="slide">
      <joint type="slide" damping="80" armature="0.5"/>
      <!-- kp/kv = 133 s⁻¹: a step is 99% done within one 50 ms control period, so the
           one-period response the controller sees is the settled one. -->
      <position kp="200000" kv="1500"/>
    </default>
    <default class="wrist">
      <joint type="hinge" damping="4" armature="0.02"/>
      <position kp="3000" kv="60"/>
    </default>
    <default class="link">
      <geom contype="0" conaffinity="0" rgba="0.65 0.67 0.72 1" density="300"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 -0.6 1.5" dir="0 0.4 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.01" rgba="0.3 0.3 0.32 1" contype="0"
          conaffinity="0"/>
    <camera name="view" pos="0.5 -0.45 0.42" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>

    <!-- Soft tissue.  Its surface is a thin layer on a vertical spring: the normal force
         is Hooke's law in the indentation, with fast, well-damped dynamics, where a soft
         MuJoCo contact would couple force and velocity over ~0.1 s.  Rest height 0.10. -->
    <body name="tissue" pos="0.5 0 0.05">
      <geom name="tissue_block" type="box" size="0.12 0.12 0.045" pos="0 0 -0.005"
            rgba="0.93 0.75 0.7 1" contype="0" conaffinity="0"/>
      <geom name="inclusion" type="sphere" size="0.008" pos="0.012 0.0 -0.005"
            rgba="0.5 0.1 0.1 1" contype="0" conaffinity="0"/>
      <body name="surface" pos="0 0 0.045">
        <joint name="tissue" type="slide" axis="0 0 1" range="-0.03 0.005" stiffness="3240"
               damping="30" springref="0"/>
        <geom name="tissue" type="box" size="0.12 0.12 0.005" rgba="0.95 0.8 0.75 1"
              mass="0.05" solref="0.004 1" friction="0.05 0.001 0.0001" priority="1"
              group="1"/>
        <!-- The layer's own inertia, stated: geoms off its centre (the fiducial below)
             would turn its principal axes, and MuJoCo's contact softness, scaled by the
             body's inverse weight at qpos0 (20 → 6.6), made the contact 1.7% stiffer. -->
        <inertial pos="0 0 0" mass="0.05" diaginertia="0.00024042 0.00024042 0.00048"/>
        <site name="surface" pos="0 0 0.005" size="0.005"/>
        <!-- A fiducial on the phantom, off the probe's reach: a bar and a block on one
             line along the body's x axis, 3 mm proud of the surface.  The surface's
             plane gives two angles; the line gives the third, the block at its +x end
             its sign, so a depth camera recovers the whole orientation.  No contact,
             and no mass: the body's inertial above is stated. -->
        <geom name="fiducial_bar" type="box" size="0.04 0.005 0.0015" pos="-0.06 0.08 0.0065"
              rgba="0.6 0.3 0.3 1" contype="0" conaffinity="0" group="1"/>
        <geom name="fiducial_block" type="box" size="0.006 0.005 0.0015" pos="0.0 0.08 0.0065"
              rgba="0.6 0.3 0.3 1" contype="0" conaffinity="0" group="1"/>
      </body>
    </body>

    <body name="gantry_x" pos="0.5 0 0.45" gravcomp="1">
      <joint name="x" class="slide" axis="1 0 0" range="-0.15 0.15"/>
      <geom class="link" type="box" size="0.03 0.03 0.03"/>
      <body name="gantry_y" gravcomp="1">
        <joint name="y" class="slide" axis="0 1 0" range="-0.15 0.15"/>
        <geom class="link" type="box" size="0.025 0.025 0.025"/>
        <body name="gantry_z" gravcomp="1">
          <joint name="z" class="slide" axis="0 0 1" range="-0.4 0.1"/>
          <geom class="link" type="capsule" fromto="0 0 0 0 0 0.25" size="0.02"/>
          <body name="wrist_yaw" gravcomp="1">
            <joint name="yaw" class="wrist" axis="0 0 1" range="-1.5 1.5"/>
            <geom class="link" type="sphere" size="0.025"/>
            <body name="wrist_pitch" gravcomp="1">
              <joint name="pitch" class="wrist" axis="0 1 0" range="-0.8 0.8"/>
              <geom class="link" type="sphere" size="0.02"/>
              <body name="wrist_roll" gravcomp="1">
                <joint name="roll" class="wrist" axis="1 0 0" range="-0.8 0.8"/>
                <geom class="link" type="cylinder" fromto="0 0 0 0 0 -0.04" size="0.02"/>
                <!-- The probe, below the force/torque sensor at the flange. -->
                <body name="probe" pos="0 0 -0.05" gravcomp="1">
                  <site name="ft" size="0.01"/>
                  <geom name="probe_body" type="box" size="0.012 0.006 0.05" pos="0 0 -0.05"
                        rgba="0.85 0.85 0.9 1" contype="0" conaffinity="0" density="800"/>
                  <geom name="probe_tip" type="box" size="0.012 0.005 0.003" pos="0 0 -0.103"
                        rgba="0.2 0.5 0.8 1" density="800"/>
                  <!-- Image plane: x lateral, −z depth; its origin on the tip's face. -->
                  <site name="probe" pos="0 0 -0.106" size="0.004"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="x" class="slide" joint="x" ctrlrange="-0.15 0.15"/>
    <position name="y" class="slide" joint="y" ctrlrange="-0.15 0.15"/>
    <position name="z" class="slide" joint="z" ctrlrange="-0.4 0.1"/>
    <position name="yaw" class="wrist" joint="yaw" ctrlrange="-1.5 1.5"/>
    <position name="pitch" class="wrist" joint="pitch" ctrlrange="-0.8 0.8"/>
    <position name="roll" class="wrist" joint="roll" ctrlrange="-0.8 0.8"/>
  </actuator>

  <sensor>
    <force name="ft_force" site="ft"/>
    <torque name="ft_torque" site="ft"/>
  </sensor>
</mujoco>

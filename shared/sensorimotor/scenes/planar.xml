<!-- A 2-link planar arm seen from above by a fixed camera that tracks points on it.

  The smallest scene with the paper's square (m = n) and overdetermined (m > n) cases:
  the task coordinates are the two joint angles, and the camera "view" tracks the tip
  (two pixel coordinates, m = n = 2) or the tip and the elbow (m = 4 > n = 2).  The arm
  moves in the horizontal plane, so gravity does not load its hinges.  The sites "tip"
  and "elbow" are the tracked points.
-->
<mujoco model="planar">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <default class="link">
      <joint type="hinge" axis="0 0 1" damping="2" armature="0.01"/>
      <geom type="capsule" size="0.025" rgba="0.65 0.67 0.72 1" contype="0" conaffinity="0"
            density="800"/>
      <position kp="5000" kv="80"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.3 -0.5 2.5" dir="0 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.01" rgba="0.3 0.3 0.32 1"/>
    <!-- Above the arm, looking down at its workspace from the -y side. -->
    <camera name="view" pos="0.3 -0.9 1.5" xyaxes="1 0 0 0 0.7809 0.6247" fovy="60"/>

    <body name="link1" pos="0 0 0.05">
      <joint name="q1" class="link" range="-3.1 3.1"/>
      <geom class="link" fromto="0 0 0 0.5 0 0"/>
      <site name="elbow" pos="0.5 0 0" size="0.015"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="q2" class="link" range="0.2 2.8"/>
        <geom class="link" fromto="0 0 0 0.4 0 0" size="0.02"/>
        <site name="tip" pos="0.4 0 0" size="0.015"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="q1" joint="q1" class="link"/>
    <position name="q2" joint="q2" class="link"/>
  </actuator>
</mujoco>

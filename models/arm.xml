<!--
  Human right arm: upper arm, forearm, and the hand holding the pointing rod.

  Template for the nominal subject (male, 1.75 m, 75 kg). absynth.plant scales it
  per subject from height and mass with de Leva's (1996) segment tables (length,
  mass, centre of mass and radii of gyration per segment); the numbers here are
  those tables applied to the nominal subject.

  Four DOF aligned with ABLE's (same names without the exo_ prefix, same axes): a
  gleno-humeral joint as three concurrent hinges in one body (abduction, flexion,
  internal rotation, applied in that order) and the elbow. The wrist is held rigid
  (the seed's subject points with a rod); the pointer site is the rod's tip,
  absynth's "hand" point.

  The arm's frame is the human shoulder centre. absynth attaches it to ABLE's world
  at ABLE's shoulder centre plus the subject's misalignment offset.

  Anatomical joint ranges (seed order q1..q4) are applied by absynth as smooth
  penalty torques; MuJoCo sees unlimited joints. Passive joint damping is the
  subject's, overridable.
-->
<mujoco model="arm">
  <compiler angle="radian" autolimits="false"/>
  <default>
    <joint type="hinge" limited="false" damping="0.10"/>
    <geom type="capsule" contype="0" conaffinity="0" group="2" rgba="0.85 0.7 0.6 1"/>
    <site size="0.01" rgba="0.2 0.6 0.9 1"/>
  </default>
  <worldbody>
    <body name="upper_arm" pos="0 0 0">
      <joint name="abduction" axis="-1 0 0" range="-0.50 2.60"/>
      <joint name="flexion" axis="0 -1 0" range="-0.90 2.90"/>
      <joint name="rotation" axis="0 0 1" range="-1.20 1.40"/>
      <inertial pos="0 0 -0.16343" mass="2.0325" diaginertia="0.013236 0.011791 0.004068"/>
      <geom fromto="0 0 0 0 0 -0.28315" size="0.045"/>
      <site name="cuff_upper" pos="0 0 -0.21236"/>
      <body name="forearm" pos="0 0 -0.28315">
        <joint name="elbow" axis="0 -1 0" range="0.05 2.50"/>
        <inertial pos="0 0 -0.12367" mass="1.2150" diaginertia="0.006766 0.006237 0.001300"/>
        <geom fromto="0 0 0 0 0 -0.27038" size="0.035"/>
        <site name="cuff_wrist" pos="0 0 -0.25686"/>
        <site name="wrist" pos="0 0 -0.27038"/>
        <body name="hand" pos="0 0 -0.27038">
          <inertial pos="0 0 -0.06843" mass="0.4575" diaginertia="0.001354 0.000903 0.000552"/>
          <geom fromto="0 0 0 0 0 -0.08663" size="0.03"/>
          <geom name="rod" fromto="0 0 -0.08663 0 0 -0.15" size="0.006" rgba="0.2 0.2 0.2 1"/>
          <site name="pointer" pos="0 0 -0.15"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>

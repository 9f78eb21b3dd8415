<!--
  ABLE: the 4-DOF upper-limb exoskeleton of CEA-LIST (Garrec et al., IROS 2008),
  right arm, as used in the seed paper (Crocher, Sahbani & Morel).

  Frame: origin at the exoskeleton's shoulder centre (where its three shoulder axes
  meet), x forward, y to the subject's left, z up. At q = 0 the arm hangs along -z.

  Joints (the seed's numbering; the chain order differs, absynth indexes by name):
    q1 exo_abduction  shoulder abduction/adduction  axis -x (positive raises the arm sideways)
    q3 exo_flexion    shoulder flexion/extension    axis -y (positive raises the arm forwards)
    q2 exo_rotation   internal/external rotation    axis +z along the upper arm (positive internal)
    q4 exo_elbow      elbow flexion/extension       axis -y (positive flexes)
  The three shoulder axes are concurrent, as on ABLE.

  ASSUMED VALUES. ABLE's masses, inertias, reflected rotor inertias and friction are
  not published in a form at hand. Every physical number below is a plausible guess
  for a ~5 kg electrically driven screw-cable exoskeleton, marked ASSUMED, and each
  is a parameter: absynth reads masses and armature from here, and the sweep config
  overrides friction, torque limits and segment lengths.

  Segment lengths: ABLE's upper-arm and forearm tubes are adjusted to each subject,
  so the elbow axis and the cuffs are re-placed per subject by absynth.plant. The
  lengths written here are those of the nominal subject (male, 1.75 m).

  No constraint rows: contacts and constraints are disabled, joints are unlimited
  (ranges are only read by absynth for its smooth penalty torques) and dry friction
  is applied by absynth as a smooth torque, not as MuJoCo frictionloss. MJX then
  skips its iterative solver, which is faster and keeps reverse-mode gradients.
-->
<mujoco model="able">
  <compiler angle="radian" autolimits="false"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <!-- eulerdamp off: joint damping is integrated explicitly, like every other
         torque of the loop (one factorisation per step instead of two) -->
    <flag contact="disable" constraint="disable" eulerdamp="disable"/>
  </option>

  <default>
    <joint type="hinge" limited="false"/>
    <geom type="capsule" contype="0" conaffinity="0" group="1" rgba="0.55 0.6 0.7 1"/>
    <site size="0.012" rgba="0.9 0.5 0.1 1"/>
  </default>

  <worldbody>
    <site name="exo_shoulder_centre" pos="0 0 0"/>
    <!-- ASSUMED: abduction housing behind and above the shoulder, 1.2 kg -->
    <body name="exo_abduction_link" pos="0 0 0">
      <joint name="exo_abduction" axis="-1 0 0" range="-0.40 2.40" armature="0.020" damping="0.15"/>
      <inertial pos="-0.05 -0.10 0.08" mass="1.2" diaginertia="0.004 0.004 0.004"/>
      <geom fromto="-0.05 -0.10 0.08 -0.05 -0.10 0.00" size="0.025"/>
      <!-- ASSUMED: flexion arc lateral to the shoulder, 0.9 kg -->
      <body name="exo_flexion_link" pos="0 0 0">
        <joint name="exo_flexion" axis="0 -1 0" range="-0.80 2.60" armature="0.020" damping="0.15"/>
        <inertial pos="0 -0.11 0" mass="0.9" diaginertia="0.003 0.003 0.003"/>
        <geom fromto="0 -0.11 0.05 0 -0.11 -0.05" size="0.02"/>
        <!-- ASSUMED: rotation guide and upper-arm tube, lateral to the arm, 1.6 kg -->
        <body name="exo_upper_arm" pos="0 0 0">
          <joint name="exo_rotation" axis="0 0 1" range="-1.10 1.30" armature="0.010" damping="0.10"/>
          <inertial pos="0 -0.06 -0.14158" mass="1.6" diaginertia="0.012 0.012 0.002"/>
          <geom fromto="0 -0.06 0 0 -0.06 -0.28315" size="0.018"/>
          <site name="exo_cuff_upper" pos="0 0 -0.21236"/>
          <!-- ASSUMED: forearm tube, 0.8 kg; pos z = -(subject upper-arm length) -->
          <body name="exo_forearm" pos="0 0 -0.28315">
            <joint name="exo_elbow" axis="0 -1 0" range="0.00 2.40" armature="0.010" damping="0.08"/>
            <inertial pos="0 -0.04 -0.10815" mass="0.8" diaginertia="0.005 0.005 0.001"/>
            <geom fromto="0 -0.04 0 0 -0.04 -0.27038" size="0.015"/>
            <site name="exo_cuff_wrist" pos="0 0 -0.25686"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <custom>
    <!-- ASSUMED: uncompensated dry (Coulomb) friction per joint, seed order q1..q4 [N m] -->
    <numeric name="dry_friction" data="0.25 0.20 0.25 0.15"/>
    <!-- ASSUMED: motor torque limits per joint, seed order q1..q4 [N m] -->
    <numeric name="torque_limit" data="40 20 40 20"/>
  </custom>
</mujoco>

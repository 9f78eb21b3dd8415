"""The parametric reaching subject: plans a pointing, holds a synergy, is noisy.

A simulated person points with a rod from a start posture beside the torso to a
target and stops. Only its muscle torques (and the exo's) move the arm.

Plan. A minimum-jerk hand path (Flash & Hogan 1985) from the start point to the
aimed target in ``movement_time`` seconds, then hold. Trial-to-trial variability:
the duration is drawn log-normally (``duration_cv``), the aim point scatters
around the target (``aim_sd``); both from the rollout's seed.

Execution, at the arm's joints (seed order q1..q4):

    tau_h = tau_ff + J^T F_hand + tau_null + noise

* ``tau_ff``: feedforward from the subject's internal model of its own arm and
  of the device, ``(1 + internal_model_error) ((M + a M_exo) qdd_plan + bias
  + D qdot_plan) + a r_exo``, where ``qdd_plan`` and ``qdot_plan`` are the
  joint acceleration and velocity that realise the planned hand acceleration
  and velocity while keeping the natural synergy, and ``D`` is the arm's own
  passive viscosity (``joint_damping``), compensated along the plan. ``a =
  exo_adaptation`` is how much of the exo's repeatable dynamics the subject has
  learnt to expect (joint-aligned, as felt through the cuffs): its inertia
  ``M_exo`` and ``r_exo``, what the exo's own Coriolis forces, the errors of the
  robot's gravity and viscous-friction compensation and its uncompensated dry
  friction ask of the arm at the current state. A practised subject (the
  seed's was installed and pointed eight times per mode) has adapted, ``a =
  1``; a naive one, ``a = 0``, is pushed off its synergy by the device. Without
  ``r_exo`` the uncompensated dry friction alone bent the transparent coupling
  so much that q3-q4, not the built-in q2-q4, was the most linear pair
  (docs/subject_ablation.md). The field is not part of what is learnt.
* ``F_hand = K_h (x_plan - x) + D_h (v_plan - v)``: task-space impedance. Its
  reflexive share compares the state it sees ``feedback_delay`` ago with the
  plan at that same moment, not with the plan of now.
* ``tau_null``: null-space impedance toward the natural synergy. The arm has
  one redundant direction ``n`` (J n = 0). The synergy is a preferred linear
  joint-velocity coupling ``c . qdot = 0`` (unit row ``c``), integrated from
  the start posture as ``c . (q - q0) = 0``. The displacement along ``n`` that
  would restore it is ``beta = -c.(q - q0) / (c . n)``, and the subject pulls
  toward it with ``K_n beta + D_n dbeta/dt`` along ``n``, a torque that moves the
  arm along ``n`` and nothing else (``null_torque``). People hold such
  task-irrelevant directions loosely (uncontrolled manifold; Scholz & Schoener
  1999), so ``K_n, D_n`` are small next to the hand impedance: this is what lets
  a viscous field of k ~ 1 N m s/rad reshape the coordination.
* ``noise``: signal-dependent motor noise, ``(floor + sd |tau|) * eta`` with
  ``eta`` an Ornstein-Uhlenbeck process of unit variance per joint (seeded).

Feedback: the impedance terms are part intrinsic (muscle visco-elasticity,
acting at once) and part reflexive (``reflex_share`` of them, seeing the state
``feedback_delay`` ago: a long-latency reflex, 50 ms by default); the internal
model is not delayed.

The default subject is healthy, with the q2-q4 coupling the seed measured on its
subject (0.75 qdot2 + qdot4 = 0). ``patient()`` holds a pathological synergy,
shoulder abduction coupled to elbow flexion, and holds it hard.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim.numerics import det3, safe_norm, spd_solve
from absynth.sim.params import Info, check_table

# Below this |c . n| (unit synergy row against the unit null direction) the synergy
# can no longer be held by null-space motion: the subject gives it up smoothly, in its
# plan and its reflexes alike (the gain cn / (cn^2 + this^2) ~ 1 / (c . n)). A plan
# that held it to a tenth of this let noisy reaches that end near ABLE's stops run
# away along n (docs/synergy_map.md).
SYNERGY_REGULARISATION = 0.05
# Damping of the plan's pseudo-inverse of J (the arm's own singularities): the value
# that damped the former least-squares solve of [J; c], now on J alone, a bias of
# (0.02 / sigma_min(J))^2, 1.1 % at the start posture (sigma_min 0.19 m) [m].
JACOBIAN_REGULARISATION = 0.02


# --- parameters, their table and the presets ------------------------------------------


class SubjectParams(NamedTuple):
    """One simulated subject (every leaf may carry a batch axis).

    Attributes:
      height: stature [m].
      mass: body mass [kg].
      female: 0 male, 1 female (de Leva tables), blends in between [-].
      pointer_length: rod tip beyond the wrist [m].
      start_posture: (4,) joint angles at the start point, seed order [rad].
      movement_time: planned reach duration [s].
      duration_cv: trial-to-trial coefficient of variation of the duration [-].
      aim_sd: trial-to-trial scatter of the aimed point, per axis [m].
      synergy: (4,) natural joint-velocity coupling row c (c . qdot = 0) [-].
      synergy_stiffness: null-space stiffness toward the synergy [N m/rad].
      synergy_damping: null-space damping toward the synergy [N m s/rad].
      hand_stiffness: task-space stiffness toward the plan [N/m].
      hand_damping: task-space damping toward the plan [N s/m].
      internal_model_error: relative error of the internal arm model [-].
      exo_adaptation: share of the exo's repeatable dynamics (inertia, and what its
        bias and friction ask beyond the robot's compensation) in the internal model [-].
      noise_sd: signal-dependent motor noise, share of |torque| [-].
      noise_floor: constant motor noise [N m].
      noise_time_constant: correlation time of the motor noise [s].
      feedback_delay: delay of the impedance feedback [s].
      reflex_share: share of the hand and synergy impedance that is reflexive (sees
        the state ``feedback_delay`` ago); the rest is intrinsic muscle impedance,
        which acts at once [-].
      joint_damping: passive joint viscosity of the arm [N m s/rad].
      retention_fast, retention_slow: per-trial retention A_f, A_s of the two-rate
        learner (``absynth.sim.learning``) [-].
      learning_rate_fast, learning_rate_slow: its learning rates B_f, B_s; 0 and 0
        switch learning off [-].
    """

    height: jax.Array
    mass: jax.Array
    female: jax.Array
    pointer_length: jax.Array
    start_posture: jax.Array
    movement_time: jax.Array
    duration_cv: jax.Array
    aim_sd: jax.Array
    synergy: jax.Array
    synergy_stiffness: jax.Array
    synergy_damping: jax.Array
    hand_stiffness: jax.Array
    hand_damping: jax.Array
    internal_model_error: jax.Array
    exo_adaptation: jax.Array
    noise_sd: jax.Array
    noise_floor: jax.Array
    noise_time_constant: jax.Array
    feedback_delay: jax.Array
    reflex_share: jax.Array
    joint_damping: jax.Array
    retention_fast: jax.Array
    retention_slow: jax.Array
    learning_rate_fast: jax.Array
    learning_rate_slow: jax.Array


SUBJECT_INFO = {
    "height": Info("m", 1.0, 2.3, "stature"),
    "mass": Info("kg", 30.0, 200.0, "body mass"),
    "female": Info("-", 0.0, 1.0, "de Leva table: 0 male, 1 female"),
    "pointer_length": Info("m", 0.0, 0.4, "rod tip beyond the wrist"),
    "start_posture": Info("rad", -3.2, 3.2, "joint angles at the start point", shape=(4,)),
    "movement_time": Info("s", 0.2, 10.0, "planned reach duration"),
    "duration_cv": Info("-", 0.0, 0.5, "trial-to-trial variability of the duration"),
    "aim_sd": Info("m", 0.0, 0.05, "trial-to-trial scatter of the aim point"),
    "synergy": Info("-", -100.0, 100.0, "natural coupling row c (c . qdot = 0)", shape=(4,)),
    "synergy_stiffness": Info("N m/rad", 0.0, 100.0, "null-space stiffness toward the synergy"),
    "synergy_damping": Info("N m s/rad", 0.0, 20.0, "null-space damping toward the synergy"),
    "hand_stiffness": Info("N/m", 0.0, 5000.0, "task-space stiffness toward the plan"),
    "hand_damping": Info("N s/m", 0.0, 500.0, "task-space damping toward the plan"),
    "internal_model_error": Info("-", -0.9, 1.0, "relative error of the internal arm model"),
    "exo_adaptation": Info("-", 0.0, 1.0, "share of the exo's dynamics in the internal model"),
    "noise_sd": Info("-", 0.0, 1.0, "signal-dependent motor noise"),
    "noise_floor": Info("N m", 0.0, 5.0, "constant motor noise"),
    "noise_time_constant": Info("s", 0.001, 1.0, "correlation time of the noise"),
    "feedback_delay": Info("s", 0.0, 0.3, "reflex delay; must not exceed sim.max_delay"),
    "reflex_share": Info("-", 0.0, 1.0, "share of the impedance that is reflexive (delayed)"),
    "joint_damping": Info("N m s/rad", 0.0, 5.0, "passive joint damping of the arm"),
    "retention_fast": Info("-", 0.0, 1.0, "per-trial retention of the fast learnt state"),
    "retention_slow": Info("-", 0.0, 1.0, "per-trial retention of the slow learnt state"),
    "learning_rate_fast": Info("-", 0.0, 1.0, "learning rate of the fast state (0: off)"),
    "learning_rate_slow": Info("-", 0.0, 1.0, "learning rate of the slow state (0: off)"),
}
check_table(SUBJECT_INFO, SubjectParams._fields, "SubjectParams")


# The seed's start point: beside the torso, elbow flexed, forearm forward.
SEED_START_POSTURE = np.array([0.4, -0.4, -0.2, 1.6])
# The seed's target, relative to the start point: ~20 cm under, 30 cm to the
# left, in front of the subject (x forward, y left, z up) [m].
PAPER_TARGET = np.array([0.10, 0.30, -0.20])
# The seed's identified natural coupling, C = [0 0.75 0 1].
PAPER_NATURAL_SYNERGY = np.array([0.0, 0.75, 0.0, 1.0])


def healthy() -> SubjectParams:
    """The default subject: the seed's healthy, right-handed adult male.

    One line of provenance per value: literature (with reference), calibrated to
    the seed (to what), or assumed.
    """
    return SubjectParams(
        height=1.75,  # assumed: near ANSUR II men's mean stature, 175.6 cm (Gordon et al. 2014)
        mass=75.0,  # assumed: a lean adult man (ANSUR II men's mean is 85.5 kg)
        female=0.0,  # the seed: "one male right-handed healthy subject (age: 25)"
        pointer_length=0.15,  # assumed: the seed does not give its rod's length
        start_posture=SEED_START_POSTURE.copy(),  # assumed angles for "beside the torso"
        movement_time=1.0,  # assumed: self-paced ~0.4 m pointing (the seed lets it be chosen)
        duration_cv=0.05,  # assumed
        aim_sd=0.005,  # assumed: 5 mm scatter of the aim per axis
        synergy=PAPER_NATURAL_SYNERGY.copy(),  # calibrated to the seed: mode 1's C = [0 0.75 0 1]
        synergy_stiffness=1.5,  # assumed: weak next to the hand's (Scholz & Schoener 1999)
        synergy_damping=0.3,  # assumed
        hand_stiffness=300.0,  # literature: endpoint stiffness 10^2-10^3 N/m (Mussa-Ivaldi 1985)
        hand_damping=20.0,  # assumed: damping ratio ~0.5 with a ~1.5 kg effective hand mass
        internal_model_error=0.0,  # assumed: a practised subject's model of its own arm
        exo_adaptation=1.0,  # assumed: familiarised with the exo before the recorded pointings
        # literature: isometric torque CV ~2 %: 1.7 % (FDI, Taylor, Christou & Enoka 2003,
        # J Neurophysiol 90:1350), lower in stronger muscle groups (Hamilton et al. 2004)
        noise_sd=0.02,
        noise_floor=0.03,  # assumed
        noise_time_constant=0.05,  # assumed: of the order of a muscle twitch
        feedback_delay=0.05,  # literature: long-latency reflex, 50-100 ms (Pruszynski & Scott 2012)
        reflex_share=0.5,  # assumed: reflexes ~double intrinsic stiffness (Nichols & Houk 1976)
        joint_damping=0.1,  # assumed: passive joint viscosity
        # The two-rate learner: Smith, Ghazizadeh & Shadmehr 2006's fit to force-field
        # adaptation (A_f 0.59, A_s 0.992, B_f 0.21, B_s 0.02).
        retention_fast=0.59,  # literature: Smith et al. 2006
        retention_slow=0.992,  # literature: Smith et al. 2006
        learning_rate_fast=0.21,  # literature: Smith et al. 2006
        learning_rate_slow=0.02,  # literature: Smith et al. 2006
    )


def patient() -> SubjectParams:
    """A hemiparetic-like subject: pathological flexor synergy held hard.

    Shoulder abduction is coupled to elbow flexion (qdot1 = 0.8 qdot4), the
    synergy is held four times as stiffly, the hand impedance is lower, the reach
    slower and noisier. One line of provenance per value it changes, as in
    ``healthy``; the values not named are the healthy subject's.
    """
    return healthy()._replace(
        # literature for the pair: shoulder abduction coupled to elbow flexion, the
        # flexion synergy (Dewald et al. 1995, Brain 118:495); the ratio 0.8 assumed
        synergy=np.array([1.0, 0.0, 0.0, -0.8]),
        synergy_stiffness=6.0,  # assumed: the coupling is obligatory, 4x the healthy spring
        synergy_damping=1.2,  # assumed: the healthy ratio to the stiffness (0.2 s)
        hand_stiffness=200.0,  # assumed: weaker, within 10^2-10^3 N/m (Mussa-Ivaldi 1985)
        hand_damping=15.0,  # assumed: damping ratio ~0.5 with the healthy hand mass
        # assumed: slower than the healthy 1.0 s, as paretic reaches are (McCrea & Eng 2005)
        movement_time=1.4,
        # assumed: paretic reaches vary more in their timing (Freitas, Gera & Scholz 2011)
        duration_cv=0.10,
        aim_sd=0.01,  # assumed: twice the healthy scatter of the aim
        # assumed: twice the healthy torque CV; stroke raises neuromotor noise
        # (McCrea & Eng 2005, Exp Brain Res 162:70)
        noise_sd=0.04,
    )


PRESETS = {"healthy": healthy, "patient": patient}


# --- one trial's plan -----------------------------------------------------------------


class ReachPlan(NamedTuple):
    """One trial's plan: min-jerk from ``start`` to ``aim`` in ``duration``."""

    start: jax.Array  # (3,) [m]
    aim: jax.Array  # (3,) [m]
    duration: jax.Array  # [s]


def draw_plan(subject: SubjectParams, start, target, key) -> ReachPlan:
    """The trial's plan, with duration and aim drawn from ``key``."""
    k_duration, k_aim = jax.random.split(key)
    z = jax.random.normal(k_duration, dtype=start.dtype)
    duration = subject.movement_time * jnp.exp(subject.duration_cv * z)
    aim = target + subject.aim_sd * jax.random.normal(k_aim, (3,), dtype=start.dtype)
    return ReachPlan(start=start, aim=aim, duration=duration)


def min_jerk(plan: ReachPlan, t):
    """Planned hand position [m], velocity [m/s], acceleration [m/s^2] at time t [s]."""
    s = jnp.clip(t / plan.duration, 0.0, 1.0)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / plan.duration
    accel = (60 * s - 180 * s**2 + 120 * s**3) / plan.duration**2
    moving = (t > 0) & (t < plan.duration)
    delta = plan.aim - plan.start
    return (
        plan.start + shape * delta,
        jnp.where(moving, rate, 0.0) * delta,
        jnp.where(moving, accel, 0.0) * delta,
    )


# --- what the subject senses and carries from step to step ----------------------------


class ArmState(NamedTuple):
    """What the subject's body knows of its arm at one step (seed order)."""

    q: jax.Array  # (4,) [rad]
    qdot: jax.Array  # (4,) [rad/s]
    hand: jax.Array  # (3,) pointer tip [m]
    jacobian: jax.Array  # (3, 4) [m/rad]
    inertia: jax.Array  # (4, 4) joint-space inertia of the arm [kg m^2]
    exo_inertia: jax.Array  # (4, 4) joint-space inertia of the exo, joint-aligned [kg m^2]
    # (4,) what the exo's own dynamics ask of the arm beyond the robot's compensation
    # (Coriolis, gravity and viscous-friction compensation errors, dry friction) [N m]
    exo_residual: jax.Array
    bias: jax.Array  # (4,) gravity + Coriolis torques of the arm [N m]


class SubjectState(NamedTuple):
    noise: jax.Array  # (4,) unit-variance OU state
    jacobian_prev: jax.Array  # (3, 4), for the Jdot qdot term
    qdot_prev: jax.Array  # (4,) the arm's velocity a step ago, for what it feels [rad/s]
    feedback: jax.Array  # (L, 8) ring buffer of hand pos/vel, synergy error/rate


def initial_state(jacobian, delay_buffer: int) -> SubjectState:
    return SubjectState(
        noise=jnp.zeros(4, jacobian.dtype),
        jacobian_prev=jacobian,
        qdot_prev=jnp.zeros(4, jacobian.dtype),
        feedback=jnp.zeros((delay_buffer, 8), jacobian.dtype),
    )


# --- the arm's redundancy and the synergy ---------------------------------------------


def null_direction(J):
    """Unit vector spanning the null space of a (3, 4) Jacobian.

    The generalised cross product of J's rows: smooth in J, no SVD, sign fixed.
    """
    cols = [J[:, j] for j in range(4)]
    minors = [det3(*[cols[j] for j in range(4) if j != i]) for i in range(4)]
    n = jnp.stack([m if i % 2 == 0 else -m for i, m in enumerate(minors)])
    return n / jnp.maximum(safe_norm(n), 1e-12)


def synergy_gain(c, n):
    """``cn / (cn^2 + SYNERGY_REGULARISATION^2)``, ``cn = c . n``: ~1 / (c . n) where the
    arm's redundant direction moves the synergy, fading where it barely does. The one
    gain by which the subject holds its synergy, in its plan and its reflexes."""
    cn = jnp.dot(c, n)
    return cn / (cn**2 + SYNERGY_REGULARISATION**2)


def synergy_resolved(J, c, n, hand):
    """The joint motion that realises a hand motion and keeps the synergy ``c . x = 0``.

    The hand's part through J's pseudo-inverse (damped by
    ``JACOBIAN_REGULARISATION``), then the motion along the unit null direction
    ``n`` that cancels its synergy component, with the subject's bounded gain
    (``synergy_gain``): exact in ``J x`` up to the damping, and in ``c . x`` up to
    the share ``rho^2 / (cn^2 + rho^2)`` (rho ``SYNERGY_REGULARISATION``) left where
    the synergy is ill posed.

    Args:
      J: (3, 4) pointer Jacobian [m/rad]; c: (4,) unit synergy row; n: (4,) unit
        null direction of J; hand: (3,) hand motion (an acceleration or a velocity).

    Returns:
      (4,) joint motion. Matrix-vector products only: a sweep's numbers are then
      the same bits whatever its batch's split over devices (tests/study/test_sweep.py).
    """
    jjt = J @ J.T + JACOBIAN_REGULARISATION**2 * jnp.eye(3, dtype=J.dtype)
    x = J.T @ spd_solve(jjt, hand)
    return x - synergy_gain(c, n) * jnp.dot(c, x) * n


def null_torque(inertia, n, magnitude):
    """A torque of ``magnitude`` along the arm's redundant direction that moves nothing else.

    ``magnitude (M n) / (n . M n)``, with ``M`` the inertia the subject's model holds:
    its work along ``n`` is ``magnitude`` per radian, as a torque along ``n`` does, and
    the acceleration it gives that model, ``magnitude n / (n . M n)``, moves no hand (J n
    = 0): Khatib's (1987) dynamically consistent null space. A torque along ``n`` itself
    accelerates the hand too (J M^-1 n != 0), which the hand impedance then fights; near
    ABLE's stops that fight pumped the null direction up in the hold until a reach ran
    away (docs/synergy_map.md).

    Args:
      inertia: (4, 4) joint-space inertia [kg m^2]; n: (4,) unit null direction of J;
        magnitude: the torque's component along n [N m].
    """
    mn = inertia @ n
    return magnitude * mn / jnp.dot(n, mn)


def synergy_error(subject: SubjectParams, q, qdot):
    """Violation of the natural synergy: ``c.(q - q0)`` [rad] and ``c.qdot`` [rad/s]."""
    c = subject.synergy / safe_norm(subject.synergy)
    return jnp.dot(c, q - subject.start_posture), jnp.dot(c, qdot)


# --- one control step's muscle torque -------------------------------------------------


def muscle_torque(
    subject: SubjectParams,
    plan: ReachPlan,
    state: SubjectState,
    arm: ArmState,
    t,
    step,
    noise_key,
    dt: float,
    learnt_now=0.0,
):
    """The subject's joint torques at one control step.

    Args:
      subject: the subject's parameters.
      plan: this trial's plan.
      state: the subject's internal state (noise, delay line).
      arm: the arm's current state.
      t: time since the start of the trial [s].
      step: integer control step (indexes the delay line and the noise draws).
      noise_key: this trial's motor-noise key.
      dt: control period [s].
      learnt_now: the interaction the subject has learnt to expect along its
        redundant direction at this instant (``absynth.sim.learning``: its learnt
        state times the planned speed profile) [N m].

    Returns:
      ``(torque, next_state, (n, expected))``: (4,) muscle torques [N m], seed
      order; the subject's next state; the arm's redundant direction and the
      cuff torque the internal model expects the exo to exert on the arm (4,)
      [N m], the reference against which the subject feels the unexpected.
    """
    x_plan, v_plan, a_plan = min_jerk(plan, t)
    J = arm.jacobian
    hand_vel = J @ arm.qdot
    err, err_rate = synergy_error(subject, arm.q, arm.qdot)

    # Delay line of what the feedback sees; delay 0 reads what was just written.
    size = state.feedback.shape[0]
    now = jnp.concatenate([arm.hand, hand_vel, err[None], err_rate[None]])
    feedback = state.feedback.at[step % size].set(now)
    lag = jnp.clip(jnp.round(subject.feedback_delay / dt), 0, size - 1).astype(step.dtype)
    back = jnp.minimum(lag, step)  # steps back the reflexes see (none before the start)
    seen = feedback[(step - back) % size]
    seen_hand, seen_vel, seen_err, seen_rate = seen[:3], seen[3:6], seen[6], seen[7]

    # Impedance = intrinsic (muscle visco-elasticity, now) + reflexive (the state seen
    # feedback_delay ago): a delayed loop alone turns 300 N/m into an oscillator.
    rho = subject.reflex_share
    seen_hand = rho * seen_hand + (1.0 - rho) * arm.hand
    seen_vel = rho * seen_vel + (1.0 - rho) * hand_vel
    seen_err = rho * seen_err + (1.0 - rho) * err
    seen_rate = rho * seen_rate + (1.0 - rho) * err_rate
    # The reflexive half compares what it senses with what the plan predicted for the
    # same moment, the efference copy delayed alike (the Smith predictor of Miall, Weir,
    # Wolpert & Stein 1993, J Mot Behav 25:203). Against the plan of now, a delayed state
    # reads as a lag of v * delay in every unperturbed reach: a phantom error that pushed
    # the hand ahead of its plan and bent the coordination (docs/subject_ablation.md).
    x_then, v_then, _ = min_jerk(plan, t - back.astype(J.dtype) * dt)
    x_ref = rho * x_then + (1.0 - rho) * x_plan
    v_ref = rho * v_then + (1.0 - rho) * v_plan
    f_hand = subject.hand_stiffness * (x_ref - seen_hand) + subject.hand_damping * (
        v_ref - seen_vel
    )
    n = null_direction(J)
    c = subject.synergy / safe_norm(subject.synergy)
    inertia = arm.inertia + subject.exo_adaptation * arm.exo_inertia
    restoring = -(subject.synergy_stiffness * seen_err + subject.synergy_damping * seen_rate)
    tau_null = null_torque(inertia, n, restoring * synergy_gain(c, n))

    # Internal model: the joint acceleration and velocity that realise the planned
    # hand acceleration and velocity with the synergy held (c . qdd = 0, c . qdot = 0),
    # then inverse dynamics, the arm's own passive viscosity included. That viscosity
    # is compensated along the plan, not at the sensed velocity: cancelling it there,
    # undelayed, would be positive velocity feedback (docs/subject_ablation.md).
    # The hand's plan first, then the motion along n that holds the synergy. A damped
    # least-squares solve of [J; c] instead fell short of the planned hand motion by
    # up to 4 % at the start posture, an error that the hand impedance then corrected
    # through J^T F, off the synergy (docs/synergy_map.md).
    # The J-dot qdot it corrects for is the plan's: J-dot along the sensed motion applied
    # to the planned velocity, the plan's own term on the plan and nothing in the hold.
    # Applied to the sensed velocity it was a velocity-squared acceleration command
    # along n, with gain ~1 / (c . n): in the hold, where the plan asks nothing, a drift
    # along n fed itself until the reach ran away (docs/synergy_map.md).
    qdot_plan = synergy_resolved(J, c, n, v_plan)
    jdot_qdot = (J - state.jacobian_prev) @ qdot_plan / dt
    qdd_plan = synergy_resolved(J, c, n, a_plan - jdot_qdot)
    passive = subject.joint_damping * qdot_plan
    tau_ff = (1.0 + subject.internal_model_error) * (inertia @ qdd_plan + arm.bias + passive)
    tau_ff = tau_ff + subject.exo_adaptation * arm.exo_residual
    # What it has learnt across trials to expect along n, it compensates.
    tau_ff = tau_ff - learnt_now * n
    # What it expects the cuffs to exert: the exo's learnt dynamics at the movement it
    # senses (proprioception: the arm's acceleration over the last step).
    qdd_felt = (arm.qdot - state.qdot_prev) / dt
    expected = -subject.exo_adaptation * (arm.exo_inertia @ qdd_felt + arm.exo_residual)

    torque = tau_ff + J.T @ f_hand + tau_null
    decay = dt / subject.noise_time_constant
    w = jax.random.normal(jax.random.fold_in(noise_key, step), (4,), dtype=J.dtype)
    eta = state.noise * (1.0 - decay) + jnp.sqrt(2.0 * decay) * w
    torque = torque + (subject.noise_floor + subject.noise_sd * jnp.abs(torque)) * eta
    next_state = SubjectState(noise=eta, jacobian_prev=J, qdot_prev=arm.qdot, feedback=feedback)
    return torque, next_state, (n, expected)

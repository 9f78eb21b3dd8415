"""The parametric reaching subject: who it is, what it plans, and its arm's redundancy.

A simulated person points with a rod from a start posture beside the torso to a
target and stops. Only its muscle torques (and the exo's) move the arm. This
module holds the subject's parameters (``SubjectParams``, their table and the
presets), one trial's plan, and the geometry of the arm's one redundant
direction; ``absynth.sim.motor`` executes the plan at each control step and
``absynth.sim.learning`` carries what the subject learns from trial to trial.

Plan. A minimum-jerk hand path (Flash & Hogan 1985) from the start point to the
aimed point, indexed not by time but by a *phase* ``s`` in [0, 1] that advances at
``1 / movement_time`` while the hand keeps up with it and slows when the hand
falls behind (``motor.phase_rate``): the reference waits for a hand the field
holds back, so the movement time emerges from the interaction. Trial-to-trial
variability: the intended duration is drawn log-normally (``duration_cv``), the
aim point scatters around the target (``aim_sd``); both from the rollout's seed.

Redundancy. The arm has four joints for a 3-D hand task: one redundant
direction ``n`` (J n = 0). The subject prefers a linear joint-velocity coupling
``c . qdot = 0`` (its synergy, unit row ``c``); the plan resolves the hand
motion into joint motion that keeps it (``synergy_resolved``).

The default subject is healthy, with the q2-q4 coupling the seed measured on its
subject (0.75 qdot2 + qdot4 = 0). ``patient()`` holds a pathological synergy,
shoulder abduction coupled to elbow flexion, and holds it hard.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim.numerics import det3, safe_norm, spd_solve
from absynth.sim.params import Assumption, Info, check_assumptions, check_table

# Below this |c . n| (unit synergy row against the unit null direction) the synergy
# can no longer be held by null-space motion: the subject gives it up smoothly, in its
# plan and its reflexes alike (the gain cn / (cn^2 + this^2) ~ 1 / (c . n)). A plan
# that held it to a tenth of this let noisy reaches that end near ABLE's stops run
# away along n (docs/synergy_map.md).
SYNERGY_REGULARISATION = 0.05
# Damping of the plan's pseudo-inverse of J (the arm's own singularities): a bias of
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
      movement_time: intended reach duration, the plan's pace when the hand keeps up [s].
      duration_cv: trial-to-trial coefficient of variation of the intended duration [-].
      aim_sd: trial-to-trial scatter of the aimed point, per axis [m].
      phase_lag_tolerance: how far the sensed hand may lag its reference before the
        plan's phase slows to half its pace [m].
      synergy: (4,) the subject's long-term joint-velocity coupling row c0
        (c . qdot = 0); the preferred one of a trial moves from it by use [-].
      joint_stiffness: (4,) intrinsic (muscle) joint stiffness, the diagonal [N m/rad].
      joint_stiffness_coupling: intrinsic cross stiffness of shoulder flexion (q3)
        and the elbow (q4), the two-joint muscles [N m/rad].
      intrinsic_damping_time: intrinsic joint damping over stiffness, B = this * K [s].
      co_contraction: factor on the intrinsic stiffness and damping, in every joint
        direction at once and with no loop delay: how hard the person co-contracts [-].
      null_acceptance_time: how long the muscles' command takes to accept a posture
        sensed along the redundant direction as its new equilibrium; faster motion
        along n the intrinsic impedance resists [s].
      hand_stiffness: reflexive hand stiffness along the minor axis of its ellipse [N/m].
      hand_stiffness_ratio: major over minor axis of that ellipse, the major axis
        along the shoulder-hand line [-].
      hand_damping: reflexive hand damping along the minor axis (same ellipse) [N s/m].
      synergy_stiffness: reflexive feedback toward the preferred synergy along the
        redundant direction [N m/rad]; minimal intervention keeps it weak.
      synergy_damping: its damping [N m s/rad].
      internal_model_error: relative error of the internal model of its own arm [-].
      noise_sd: signal-dependent motor noise, share of |torque| [-].
      noise_floor: constant motor noise [N m].
      noise_time_constant: correlation time of the motor noise [s].
      feedback_delay: delay of every reflex and of what the internal model of the
        device knows of the arm's posture [s].
      joint_damping: passive joint viscosity of the arm [N m s/rad].
      retention_fast, retention_slow: per-trial retention A_f, A_s of the two-rate
        error-based learner of the device (``absynth.sim.learning``) [-].
      learning_rate_fast, learning_rate_slow: its learning rates B_f, B_s; 0 and 0
        switch error-based learning off [-].
      use_dependent_rate: share of the way the preferred synergy moves per trial toward
        the coordination just performed; 0 switches use-dependent learning off [-].
      use_dependent_retention: per-trial retention of that shift (1 - its decay
        toward the long-term synergy) [-].
    """

    height: jax.Array
    mass: jax.Array
    female: jax.Array
    pointer_length: jax.Array
    start_posture: jax.Array
    movement_time: jax.Array
    duration_cv: jax.Array
    aim_sd: jax.Array
    phase_lag_tolerance: jax.Array
    synergy: jax.Array
    joint_stiffness: jax.Array
    joint_stiffness_coupling: jax.Array
    intrinsic_damping_time: jax.Array
    co_contraction: jax.Array
    null_acceptance_time: jax.Array
    hand_stiffness: jax.Array
    hand_stiffness_ratio: jax.Array
    hand_damping: jax.Array
    synergy_stiffness: jax.Array
    synergy_damping: jax.Array
    internal_model_error: jax.Array
    noise_sd: jax.Array
    noise_floor: jax.Array
    noise_time_constant: jax.Array
    feedback_delay: jax.Array
    joint_damping: jax.Array
    retention_fast: jax.Array
    retention_slow: jax.Array
    learning_rate_fast: jax.Array
    learning_rate_slow: jax.Array
    use_dependent_rate: jax.Array
    use_dependent_retention: jax.Array


SUBJECT_INFO = {
    "height": Info("m", 1.0, 2.3, "stature"),
    "mass": Info("kg", 30.0, 200.0, "body mass"),
    "female": Info("-", 0.0, 1.0, "de Leva table: 0 male, 1 female"),
    "pointer_length": Info("m", 0.0, 0.4, "rod tip beyond the wrist"),
    "start_posture": Info("rad", -3.2, 3.2, "joint angles at the start point", shape=(4,)),
    "movement_time": Info("s", 0.2, 10.0, "intended reach duration"),
    "duration_cv": Info("-", 0.0, 0.5, "trial-to-trial variability of the duration"),
    "aim_sd": Info("m", 0.0, 0.05, "trial-to-trial scatter of the aim point"),
    "phase_lag_tolerance": Info(
        "m", 0.0, 1.0, "hand lag at which the plan's phase slows to half", open_low=True
    ),
    "synergy": Info("-", -100.0, 100.0, "long-term coupling row c0 (c . qdot = 0)", shape=(4,)),
    "joint_stiffness": Info("N m/rad", 0.0, 200.0, "intrinsic joint stiffness", shape=(4,)),
    "joint_stiffness_coupling": Info(
        "N m/rad", -50.0, 50.0, "intrinsic shoulder-flexion / elbow cross stiffness"
    ),
    "intrinsic_damping_time": Info("s", 0.0, 0.5, "intrinsic damping over stiffness"),
    "co_contraction": Info(
        "-", 0.0, 10.0, "factor on intrinsic stiffness and damping (co-contraction)", open_low=True
    ),
    "null_acceptance_time": Info(
        "s", 0.005, 5.0, "time to accept a drift along the redundant direction"
    ),
    "hand_stiffness": Info("N/m", 0.0, 5000.0, "reflexive hand stiffness, minor axis"),
    "hand_stiffness_ratio": Info("-", 1.0, 10.0, "major over minor axis of the hand ellipse"),
    "hand_damping": Info("N s/m", 0.0, 500.0, "reflexive hand damping, minor axis"),
    "synergy_stiffness": Info("N m/rad", 0.0, 100.0, "reflexive feedback toward the synergy"),
    "synergy_damping": Info("N m s/rad", 0.0, 20.0, "its damping"),
    "internal_model_error": Info("-", -0.9, 1.0, "relative error of the internal arm model"),
    "noise_sd": Info("-", 0.0, 1.0, "signal-dependent motor noise"),
    "noise_floor": Info("N m", 0.0, 5.0, "constant motor noise"),
    "noise_time_constant": Info("s", 0.001, 1.0, "correlation time of the noise"),
    "feedback_delay": Info("s", 0.0, 0.3, "reflex delay; must not exceed sim.max_delay"),
    "joint_damping": Info("N m s/rad", 0.0, 5.0, "passive joint damping of the arm"),
    "retention_fast": Info("-", 0.0, 1.0, "per-trial retention of the fast device model"),
    "retention_slow": Info("-", 0.0, 1.0, "per-trial retention of the slow device model"),
    "learning_rate_fast": Info("-", 0.0, 1.0, "learning rate of the fast state (0: off)"),
    "learning_rate_slow": Info("-", 0.0, 1.0, "learning rate of the slow state (0: off)"),
    "use_dependent_rate": Info("-", 0.0, 1.0, "use-dependent learning rate (0: off)"),
    "use_dependent_retention": Info("-", 0.0, 1.0, "per-trial retention of the use shift"),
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
        # assumed: the phase halves its pace 2 cm behind (5 % of the reach), the
        # phase-stopping of dynamic movement primitives (Ijspeert et al. 2013, Neural
        # Comput 25:328) with a tolerance of our choosing
        phase_lag_tolerance=0.02,
        synergy=PAPER_NATURAL_SYNERGY.copy(),  # calibrated to the seed: mode 1's C = [0 0.75 0 1]
        # literature: torque-independent joint stiffness during reaching, shoulder 10.8 and
        # elbow 8.67 N m/rad (K0 of Tee, Burdet, Chew & Milner 2004, Biol Cybern 90:368);
        # the two shoulder DOFs the planar data do not cover assumed as the shoulder's
        joint_stiffness=np.array([10.8, 10.8, 10.8, 8.67]),
        joint_stiffness_coupling=2.67,  # literature: the same K0's cross terms, 2.83 and 2.51
        # assumed: damping 0.1 s x stiffness. Limb models of the Burdet group use 0.05 s (J
        # Neurosci 2009, 29:12606, Table 1: B = 0.05 K); with it the 50-60 ms hand reflex of
        # light people oscillated (2 of 8 sampled subjects), which people's arms do not
        intrinsic_damping_time=0.1,
        # by definition: K0 above is the stiffness of relaxed reaching; co-contraction raises
        # stiffness and viscosity together (Gomi & Osu 1998, J Neurosci 18:8965)
        co_contraction=1.0,
        # assumed: as long as the long-latency loop (50 ms), the acceptance it gave before
        # it had a parameter of its own; plausible 0.02-1 s. Longer holds the coordination
        # a little harder (docs/own_coordination.md)
        null_acceptance_time=0.05,
        # assumed: reflexes about double the intrinsic stiffness (Nichols & Houk 1976); the
        # intrinsic K0 above gives the hand ~100-250 N/m at the start posture
        hand_stiffness=150.0,
        # literature: the hand's stiffness ellipse, its major axis along the shoulder-hand
        # line (Mussa-Ivaldi, Hogan & Bizzi 1985, J Neurosci 5:2732). The intrinsic stiffness
        # mapped through J makes most of it; this reflex share of 1.5 gives the whole hand a
        # ratio of ~2.3 at the start posture (assumed within their shapes). 2.5 put 475-520
        # N/m of 57 ms reflex along the major axis of two of 8 sampled people, who oscillated.
        hand_stiffness_ratio=1.5,
        hand_damping=10.0,  # assumed: damping ratio ~0.5 with a ~1.5 kg effective hand mass
        # assumed: weak, delayed feedback along the task-irrelevant direction (minimal
        # intervention, Todorov & Jordan 2002; Scholz & Schoener 1999)
        synergy_stiffness=1.5,
        synergy_damping=0.3,  # assumed: 0.2 s of the stiffness
        internal_model_error=0.0,  # assumed: a practised subject's model of its own arm
        # literature: isometric torque CV ~2 %: 1.7 % (FDI, Taylor, Christou & Enoka 2003,
        # J Neurophysiol 90:1350), lower in stronger muscle groups (Hamilton et al. 2004)
        noise_sd=0.02,
        noise_floor=0.03,  # assumed
        noise_time_constant=0.05,  # assumed: of the order of a muscle twitch
        feedback_delay=0.05,  # literature: long-latency reflex, 50-100 ms (Pruszynski & Scott 2012)
        joint_damping=0.1,  # assumed: passive joint viscosity
        # The two-rate learner: Smith, Ghazizadeh & Shadmehr 2006's fit to force-field
        # adaptation (A_f 0.59, A_s 0.992, B_f 0.21, B_s 0.02).
        retention_fast=0.59,  # literature: Smith et al. 2006
        retention_slow=0.992,  # literature: Smith et al. 2006
        learning_rate_fast=0.21,  # literature: Smith et al. 2006
        learning_rate_slow=0.02,  # literature: Smith et al. 2006
        # calibrated (CALIBRATED): the habit follows what was performed and the plan
        # follows the habit, so a persistent bias d of the device (its dry friction)
        # settles the preference at rate / (1 - retention) d from the subject's own. 0.02
        # makes that gain 1: the habit never carries the coordination further than what
        # shaped it (0.1, gain 5, drifted 28 deg in 100 transparent trials, chosen after
        # that drift was measured: docs/own_coordination.md). Diedrichsen et al.
        # 2010 (J Neurosci 30:5159), Verstynen & Sabes 2011 (J Neurosci 31:10050) and Huang
        # et al. 2011 (Neuron 70:787) show the bias, not a per-trial rate of a joint-space
        # synergy we could transcribe; plausible 0.005-0.1
        use_dependent_rate=0.02,
        # assumed: a decay time of ~50 trials, between the two-rate model's fast (~2) and
        # slow (~125): their use-dependent after-effect outlasts the error-based one
        use_dependent_retention=0.98,
    )


def patient() -> SubjectParams:
    """A hemiparetic-like subject: pathological flexor synergy held hard.

    Shoulder abduction is coupled to elbow flexion (qdot1 = 0.8 qdot4), the
    synergy is held four times as hard, the hand feedback is weaker, the reach
    slower and noisier. One line of provenance per value it changes, as in
    ``healthy``; the values not named are the healthy subject's.
    """
    return healthy()._replace(
        # literature for the pair: shoulder abduction coupled to elbow flexion, the
        # flexion synergy (Dewald et al. 1995, Brain 118:495); the ratio 0.8 assumed
        synergy=np.array([1.0, 0.0, 0.0, -0.8]),
        synergy_stiffness=6.0,  # assumed: the coupling is obligatory, 4x the healthy feedback
        synergy_damping=1.2,  # assumed: the healthy ratio to the stiffness (0.2 s)
        hand_stiffness=100.0,  # assumed: weaker reflexive hand feedback than the healthy 150
        hand_damping=7.0,  # assumed: the healthy ratio to the stiffness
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

# The healthy preset's values that are not measured facts of one person: each with the
# range a referee would accept and its provenance (the one-line comments in ``healthy``
# say why each default). ``absynth assumptions`` lists them; the anthropometry and the
# start posture are a population's variability, not the model's uncertainty.
L, A, C = "literature: ", "assumed: ", "calibrated: "
SUBJECT_ASSUMPTIONS = {
    "synergy": Assumption(
        0.8, 1.2, C + "the seed's mode 1 coupling (subject.CALIBRATED); its ratio +-20 %", True
    ),
    "pointer_length": Assumption(0.05, 0.30, A + "the seed does not give its rod's length"),
    "movement_time": Assumption(0.7, 1.5, A + "a self-paced ~0.4 m pointing"),
    "duration_cv": Assumption(0.02, 0.10, A + "trial-to-trial timing variability"),
    "aim_sd": Assumption(0.002, 0.015, A + "scatter of the aimed point per axis"),
    "phase_lag_tolerance": Assumption(0.01, 0.05, A + "phase stopping (Ijspeert et al. 2013)"),
    "joint_stiffness": Assumption(
        0.7, 1.4, L + "Tee et al. 2004's K0; people differ by tens of %", factor=True
    ),
    "joint_stiffness_coupling": Assumption(
        0.7, 1.4, L + "Tee et al. 2004's cross terms (2.51-2.83)", factor=True
    ),
    "intrinsic_damping_time": Assumption(
        0.05, 0.15, A + "B / K; the Burdet group's limb models use 0.05 s"
    ),
    "co_contraction": Assumption(1.0, 2.0, A + "relaxed reaching to twice (Gomi & Osu 1998)"),
    "null_acceptance_time": Assumption(
        0.02, 1.0, A + "how fast the command accepts a drift along n (docs/own_coordination.md)"
    ),
    "hand_stiffness": Assumption(100.0, 300.0, A + "the reflex share of a few hundred N/m"),
    "hand_stiffness_ratio": Assumption(
        1.0, 2.5, A + "within Mussa-Ivaldi, Hogan & Bizzi 1985's ellipse shapes"
    ),
    "hand_damping": Assumption(5.0, 20.0, A + "damping ratio ~0.5 at ~1.5 kg of hand"),
    "synergy_stiffness": Assumption(
        0.5, 6.0, C + "weak enough for the seed's k = 1 to act (subject.CALIBRATED)"
    ),
    "synergy_damping": Assumption(0.1, 1.2, A + "0.2 s of the synergy stiffness"),
    "internal_model_error": Assumption(-0.1, 0.1, A + "a practised model of one's own arm"),
    "noise_sd": Assumption(0.01, 0.04, L + "isometric torque CV ~2 % (Taylor et al. 2003)"),
    "noise_floor": Assumption(0.0, 0.1, A + "constant motor noise"),
    "noise_time_constant": Assumption(0.02, 0.1, A + "of the order of a muscle twitch"),
    "feedback_delay": Assumption(
        0.03, 0.08, L + "long-latency reflexes, 50-100 ms (Pruszynski & Scott 2012)"
    ),
    "joint_damping": Assumption(0.05, 0.3, A + "passive joint viscosity"),
    "retention_fast": Assumption(
        0.59, 0.85, L + "Smith et al. 2006 (0.59) to Joiner & Smith 2008 (0.85)"
    ),
    "retention_slow": Assumption(
        0.988, 0.998, L + "Huang & Shadmehr 2009 (0.988) to Joiner & Smith 2008 (0.998)"
    ),
    "learning_rate_fast": Assumption(
        0.08, 0.21, L + "Huang & Shadmehr 2009 (0.08) to Smith et al. 2006 (0.21)"
    ),
    "learning_rate_slow": Assumption(
        0.02, 0.04, L + "Smith et al. 2006 (0.02) to Huang & Shadmehr 2009 (0.04)"
    ),
    "use_dependent_rate": Assumption(
        0.005, 0.1, C + "habit loop gain 1, after the drift it gave (subject.CALIBRATED)"
    ),
    "use_dependent_retention": Assumption(
        0.9, 0.995, A + "a decay of 10-200 trials, outlasting the fast learner"
    ),
}
# This module's own assumed constants (not settable: they shape the model's equations).
MODULE_ASSUMPTIONS = {
    "SYNERGY_REGULARISATION": Assumption(0.02, 0.1, A + "where the synergy fades (|c . n|)"),
    "JACOBIAN_REGULARISATION": Assumption(0.01, 0.05, A + "the plan's damped pseudo-inverse"),
}
del L, A, C
check_assumptions(SUBJECT_ASSUMPTIONS, SubjectParams._fields, "SubjectParams")

# The defaults set from one of the seed's results (their provenance says "calibrated to"):
# a claim that tests that result tests the calibration, not the model.
CALIBRATED = {
    "synergy": "the healthy preset's synergy is the seed's mode 1 result, "
    "C = [0 0.75 0 1] identified from its transparent pointings (its Fig. 4)",
    "synergy_stiffness": "1.5 N m/rad (and synergy_damping 0.3) was chosen weak enough that "
    "the seed's k = 1 field reshapes the coordination, as its mode 3 does (its Fig. 6); "
    "minimal intervention says weak, not how weak",
    "use_dependent_rate": "0.02 (a habit of loop gain 1) was chosen after the drift of the "
    "coordination in 100 transparent trials was measured at 0.1 and 0.03 "
    "(docs/own_coordination.md; experiments/own_coordination.toml's claims calibrate it)",
    "familiarisation": "10 practice trials (run.familiarisation, experiment.familiarisation, "
    "learning.FAMILIARISATION_TRIALS): the seed does not say how long its subject practised; "
    "with 2 the practised subject's mode 1 bent its q2-q4 slope past 10 % of the seed's "
    "(its Fig. 4)",
}


def intrinsic_stiffness(subject: SubjectParams, xp=jnp):
    """(4, 4) intrinsic joint stiffness: the diagonal and the q3-q4 two-joint terms, times
    the co-contraction factor (it scales every joint direction at once) [N m/rad].
    ``xp``: ``jax.numpy`` (in a rollout) or ``numpy`` (host-side analysis)."""
    K = xp.diag(xp.asarray(subject.joint_stiffness))
    pair = xp.asarray(np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float))
    coupling = xp.asarray(subject.joint_stiffness_coupling)
    return xp.asarray(subject.co_contraction) * (K + coupling * pair)


def hand_shape(hand, shoulder, ratio):
    """(3, 3) shape of the hand's impedance ellipse: 1 across, ``ratio`` along the
    shoulder-hand line (Mussa-Ivaldi, Hogan & Bizzi 1985)."""
    u = hand - shoulder
    u = u / jnp.maximum(safe_norm(u), 1e-9)
    return jnp.eye(3, dtype=hand.dtype) + (ratio - 1.0) * jnp.outer(u, u)


# --- one trial's plan -----------------------------------------------------------------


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


def synergy_error(c, start_posture, q, qdot):
    """Violation of a unit synergy row c: ``c.(q - q0)`` [rad] and ``c.qdot`` [rad/s]."""
    return jnp.dot(c, q - start_posture), jnp.dot(c, qdot)


def unit(c):
    """A coupling row (or rows, the last axis) scaled to unit length."""
    return c / jnp.maximum(safe_norm(c, keepdims=True), 1e-12)

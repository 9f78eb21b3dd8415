"""The types of a rollout: its static settings, its inputs and what it returns.

``SimConfig`` is static (changing it recompiles); a ``Scenario`` is arrays only
and may carry a batch axis on any leaf; a rollout returns an ``Outcome``: the
reaching phase's ``ReachSums``, the 100 Hz hand path and, when recorded, the
100 Hz ``Trace``.
"""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import numpy as np

from absynth.sim.controller import FieldParams
from absynth.sim.dynamics import DYNAMICS
from absynth.sim.learning import LearnerState
from absynth.sim.params import Info
from absynth.sim.plant import PlantParams
from absynth.sim.subject import SubjectParams


@dataclass(frozen=True)
class SimConfig:
    """Static settings of a rollout (changing one recompiles).

    Attributes:
      duration: simulated time per reach [s].
      substeps: physics steps per control period (``plant.dt``, the robot's 1 kHz
        period): the plant is integrated at ``plant.dt / substeps`` while the robot's
        motor torque and the subject's muscle torque are held (zero-order hold) from
        one control update to the next.
      decimation: control steps per recorded sample (1 kHz / 10 = 100 Hz, the
        seed's recording rate).
      max_delay: longest feedback delay the delay line can hold [s].
      record: keep full 100 Hz traces (memory); metrics never need them.
      remat: rematerialise each 100 Hz sample (``jax.checkpoint``), so reverse
        mode stores one carry per sample, not per step. Only for code that takes
        reverse-mode gradients (``absynth tune``); it costs forward programs
        compile time and nothing else.
      elastic: build the elastic law's reference each rollout and apply its field
        (``absynth.sim.elastic``; ``controller.law = "elastic"``); off, the program
        has none of it.
      coupling_pair: the two joints (1-based, seed order) whose velocity
        regression gives ``coupling_slope`` / ``coupling_r2``: q4 on q2.
      reach_margin: time after the planned duration still counted as the
        reaching phase [s].
      speed_threshold: hand speed that marks movement [m/s].
      max_joint_speed: joint speed beyond which a rollout is diverged [rad/s].
      unroll: control steps per iteration of the inner scan (speed only: the
        same arithmetic, so the same results; see benchmarks/NOTES.md).
      dynamics: how the plant is evaluated, ``"chain"`` (closed form for its hinge
        chains, the default) or ``"mjx"`` (MJX's general stages); the two agree to
        rounding (``absynth.sim.dynamics.DYNAMICS``, benchmarks/NOTES.md).
      lanes: the lanes per device the program is compiled for, where its caller
        knows them (``sim.batch.Engine`` does); None: many. Speed only: it picks the
        form of the chain's arithmetic on a CPU (``sim.chain.WRITE_LANES``).
    """

    duration: float = 2.0
    substeps: int = 1
    decimation: int = 10
    max_delay: float = 0.1
    record: bool = False
    remat: bool = False
    elastic: bool = False
    coupling_pair: tuple = (2, 4)
    reach_margin: float = 0.25
    speed_threshold: float = 0.05
    max_joint_speed: float = 50.0
    unroll: int = 1
    dynamics: str = "chain"
    lanes: int | None = None

    def __post_init__(self):
        if self.dynamics not in DYNAMICS:
            raise ValueError(
                f"SimConfig.dynamics {self.dynamics!r}: allowed are "
                + "; ".join(f"{k!r} ({v})" for k, v in DYNAMICS.items())
            )
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"SimConfig.substeps {self.substeps!r}: a whole number >= 1")
        if self.lanes is not None and (not isinstance(self.lanes, int) or self.lanes < 1):
            raise ValueError(f"SimConfig.lanes {self.lanes!r}: a whole number >= 1, or None")

    def steps(self, dt: float) -> int:
        n = round(self.duration / dt)
        if n <= 0 or n % self.decimation:
            raise ValueError(
                f"duration {self.duration} s at dt {dt} s must be a positive whole number "
                f"of {self.decimation}-step samples"
            )
        return n

    def physics_steps(self, dt: float) -> int:
        """Physics steps of a reach at control period ``dt`` (what a step rate counts)."""
        return self.steps(dt) * self.substeps

    def delay_buffer(self, dt: float) -> int:
        return round(self.max_delay / dt) + 1

    def sample_times(self, dt: float, n_samples: int):
        """Instants of the 100 Hz samples [s]: sample j at j * decimation * dt."""
        return np.arange(n_samples) * self.decimation * dt


# The settings a sweep's [sim] table may change (the rest are fixed by design).
SIM_INFO = {
    "duration": Info("s", 0.01, 60.0, "simulated time per reach"),
    "max_delay": Info("s", 0.0, 0.3, "longest feedback delay any point uses"),
    "reach_margin": Info(
        "s", 0.0, 5.0, "time after the planned duration counted as the reaching phase"
    ),
    "speed_threshold": Info("m/s", 0.0, 1.0, "hand speed that marks movement", open_low=True),
    "coupling_pair": Info("-", 1, 4, "joints (1-based) of coupling_slope/_r2", shape=(2,)),
}


class Scenario(NamedTuple):
    """Everything that varies between rollouts (arrays; vmap over any leaf)."""

    field: FieldParams
    subject: SubjectParams
    plant: PlantParams
    target: jax.Array  # (3,) target relative to the start point [m]
    seed: jax.Array  # () uint32 noise seed
    learnt: LearnerState  # what the subject brings from earlier trials (sim/learning.py)


class ReachSums(NamedTuple):
    """Reductions accumulated over the reaching phase (or the whole reach)."""

    steps: jax.Array  # control steps in the reaching phase
    energy: jax.Array  # sum tau_c . qdot dt, true velocity [J]
    energy_measured: jax.Array  # same on the controller's velocity estimate [J]
    violation_sq: jax.Array  # sum |P qdot|^2
    speed_sq: jax.Array  # sum |qdot|^2
    qdot_sum: jax.Array  # (4,) sum qdot (exo joints)
    qdot_outer: jax.Array  # (4, 4) sum qdot qdot^T
    cuff_upper: jax.Array  # sum |F_upper| [N]
    cuff_wrist: jax.Array  # sum |F_wrist| [N]
    effort: jax.Array  # sum |tau_h|^2 dt [N^2 m^2 s]
    plan_dev_sq: jax.Array  # sum |x - x_plan|^2 [m^2]
    capped_steps: jax.Array  # steps where alpha was capped (k > 0)
    peak_speed: jax.Array  # max hand speed over the whole reach [m/s]
    onset_time: jax.Array  # first time the hand speed exceeds the threshold [s]
    stop_time: jax.Array  # when the reach stops: first time, after the speed has risen
    # above twice the threshold, that it falls below it again [s]; -1 until then
    end_position: jax.Array  # (3,) hand position at the stop (or now, before it) [m]
    diverged: jax.Array  # bool
    diverged_step: jax.Array  # first diverged control step, -1 if none
    felt: jax.Array  # sum psi n.tau dt: tau the felt cuff torque, psi the planned speed
    # profile at the reference's phase [N m s]
    expected: jax.Array  # sum psi n.tau_hat dt: tau_hat what the device model expected [N m s]
    felt_basis: jax.Array  # sum psi^2 dt [s]
    device_gram: jax.Array  # (13, 13) sum phi phi^T dt, phi the device model's features
    device_cross: jax.Array  # (13, 4) sum phi tau^T dt [N m s]
    device_error_sq: jax.Array  # sum |tau - tau_hat|^2 dt [N^2 m^2 s]
    arm_second_moment: jax.Array  # (4, 4) sum qdot qdot^T dt of the arm's joints [rad^2/s]
    phase_end: jax.Array  # when the reference's phase reached 1 [s]; -1 until then
    last_speed: jax.Array  # hand speed at the latest step [m/s]: the threshold crossings
    # above are interpolated between two steps, so the times are differentiable
    field_sq: jax.Array  # sum |tau_c|^2 [N^2 m^2]
    field_jitter_sq: jax.Array  # sum |tau_c - tau_c of the step before|^2 [N^2 m^2]


class Trace(NamedTuple):
    """Signals sampled at 100 Hz (exo joints in seed order)."""

    q: jax.Array  # (4,) exo joint angles [rad]
    qdot: jax.Array  # (4,) true exo joint velocity [rad/s]
    qdot_est: jax.Array  # (4,) controller's estimate [rad/s]
    tau_c: jax.Array  # (4,) field torque [N m]
    tau_m: jax.Array  # (4,) motor torque [N m]
    tau_h: jax.Array  # (4,) subject's muscle torque [N m]
    arm_q: jax.Array  # (4,) human joint angles [rad]
    arm_qdot: jax.Array  # (4,) human joint velocity [rad/s]
    hand_vel: jax.Array  # (3,) [m/s]
    wrist: jax.Array  # (3,) [m]
    plan: jax.Array  # (3,) the hand reference at the plan's current phase [m]
    phase: jax.Array  # the reference's phase, 0 to 1 [-]
    tau_expected: jax.Array  # (4,) cuff torque the device model expected [N m]
    cuff_force_upper: jax.Array  # (3,) force on the arm [N]
    cuff_force_wrist: jax.Array  # (3,) [N]
    power: jax.Array  # tau_c . qdot [W]


TRACE_UNITS = {
    "q": "rad",
    "qdot": "rad/s",
    "qdot_est": "rad/s",
    "tau_c": "N m",
    "tau_m": "N m",
    "tau_h": "N m",
    "arm_q": "rad",
    "arm_qdot": "rad/s",
    "hand_vel": "m/s",
    "wrist": "m",
    "plan": "m",
    "phase": "-",
    "tau_expected": "N m",
    "cuff_force_upper": "N",
    "cuff_force_wrist": "N",
    "power": "W",
}
assert tuple(TRACE_UNITS) == Trace._fields


class Outcome(NamedTuple):
    """What one rollout returns."""

    sums: ReachSums
    hand: jax.Array  # (S, 3) pointer-tip path at 100 Hz, sample j at t = j * decimation * dt
    start: jax.Array  # (3,) start point [m]
    target: jax.Array  # (3,) target point [m]
    reach_window: jax.Array  # length of the reaching phase [s]
    projector: jax.Array  # (4, 4) the field's projector P of C
    trace: Trace | None

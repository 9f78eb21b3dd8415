"""One simulated reach: ABLE + arm + cuffs + sensors + controller + subject.

``rollout`` is a pure function of a ``Scenario`` (arrays only), so it vmaps
over any of its leaves (gains, C, subject and plant parameters, targets, seeds)
and differentiates with respect to any of them. It is one ``lax.scan`` at the
control rate (1 kHz): an outer scan over 100 Hz samples, each a rematerialised
(``jax.checkpoint``) inner scan of ``decimation`` control steps, so reverse mode
stores one carry per sample, not per step.

Each control step, in order (seed Fig. 1):

1. MJX position and velocity stages at the current state;
2. encoders quantise the exo's q, the velocity is differentiated and filtered;
3. the constraint field ``tau_c`` from the estimated velocity (projector P
   computed once per rollout);
4. ``tau_m = tau_g + tau_f + tau_c`` with identified compensation, saturated;
   the exo's uncompensated dry friction and its smooth end stops;
5. cuff spring-dampers between exo and arm sites (forces = F/T readings);
6. the subject's muscle torques; the arm's smooth anatomical limits;
7. MJX acceleration and semi-implicit Euler integration.

Reductions over the reaching phase are accumulated in the scan (sums, not
traces), and the pointer-tip path is kept at 100 Hz for the hand-path metrics;
full 100 Hz traces only when ``SimConfig.record`` asks for them.
"""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim import anthropometry, controller, exo_loop
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.controller import FieldParams
from absynth.sim.numerics import safe_norm, soft_limit_torque
from absynth.sim.params import Info
from absynth.sim.plant import Plant, PlantParams
from absynth.sim.subject import SubjectParams


@dataclass(frozen=True)
class SimConfig:
    """Static settings of a rollout (changing one recompiles).

    Attributes:
      duration: simulated time per reach [s].
      decimation: control steps per recorded sample (1 kHz / 10 = 100 Hz, the
        seed's recording rate).
      max_delay: longest feedback delay the delay line can hold [s].
      record: keep full 100 Hz traces (memory); metrics never need them.
      coupling_pair: the two joints (1-based, seed order) whose velocity
        regression gives ``coupling_slope`` / ``coupling_r2``: q4 on q2.
      reach_margin: time after the planned duration still counted as the
        reaching phase [s].
      speed_threshold: hand speed that marks movement [m/s].
      max_joint_speed: joint speed beyond which a rollout is diverged [rad/s].
      unroll: control steps per iteration of the inner scan (speed only: the
        same arithmetic, so the same results; see benchmarks/NOTES.md).
    """

    duration: float = 2.0
    decimation: int = 10
    max_delay: float = 0.0
    record: bool = False
    coupling_pair: tuple = (2, 4)
    reach_margin: float = 0.25
    speed_threshold: float = 0.05
    max_joint_speed: float = 50.0
    unroll: int = 1

    def steps(self, dt: float) -> int:
        n = round(self.duration / dt)
        if n <= 0 or n % self.decimation:
            raise ValueError(
                f"duration {self.duration} s at dt {dt} s must be a positive whole number "
                f"of {self.decimation}-step samples"
            )
        return n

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


# The controller's defaults, the one place they are set: transparent (k = 0), the
# seed's identified natural coupling C = [0 0.75 0 1], alpha capped at ALPHA_MAX.
FIELD_DEFAULTS = FieldParams(
    k=0.0, eps=0.0, C=subj.PAPER_NATURAL_SYNERGY[None].tolist(), alpha_max=controller.ALPHA_MAX
)


class Scenario(NamedTuple):
    """Everything that varies between rollouts (arrays; vmap over any leaf)."""

    field: FieldParams
    subject: SubjectParams
    plant: PlantParams
    target: jax.Array  # (3,) target relative to the start point [m]
    seed: jax.Array  # () uint32 noise seed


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
    last_moving_time: jax.Array  # last time it does [s]
    end_position: jax.Array  # (3,) hand position at that last time [m]
    diverged: jax.Array  # bool
    diverged_step: jax.Array  # first diverged control step, -1 if none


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
    plan: jax.Array  # (3,) planned hand position [m]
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
    trace: Trace | None


class _Carry(NamedTuple):
    qpos: jax.Array  # the physical state; everything else in mjx.Data is derived
    qvel: jax.Array
    estimator: exo_loop.Estimator
    subject: subj.SubjectState
    sums: ReachSums
    step: jax.Array


def rollout(plant: Plant, cfg: SimConfig, sc: Scenario) -> Outcome:
    """Simulate one reach (see module docstring). Pure; jit/vmap/grad-able."""
    # Full float32 products: a GPU's default (TF32) would cost the physics 3 digits.
    with jax.default_matmul_precision("highest"):
        return _rollout(plant, cfg, sc)


CUFFS = (("exo_cuff_upper", "arm_cuff_upper"), ("exo_cuff_wrist", "arm_cuff_wrist"))


class _Reach(NamedTuple):
    """Per-rollout constants, computed once before the scan."""

    model: object  # the subject's mjx.Model
    d0: object  # mjx.Data at the start posture
    P: jax.Array  # (4, 4) projector of the field's C
    cuff_rest: tuple  # per cuff: (3,) arm site offset in the exo site's frame at the start [m]
    start: jax.Array  # (3,) start point [m]
    target: jax.Array  # (3,) target point [m]
    plan: subj.ReachPlan
    window: jax.Array  # length of the reaching phase [s]
    noise_key: jax.Array


def _reach(plant: Plant, cfg: SimConfig, sc: Scenario) -> _Reach:
    """The subject's model, the start state, the projector, cuff rest offsets, the plan."""
    lay = plant.layout
    pp, sp = sc.plant, sc.subject
    seg = anthropometry.segments(sp.height, sp.mass, sp.female)
    m = plant_lib.subject_model(
        plant,
        seg,
        pp.misalignment,
        sp.pointer_length,
        pp.exo_damping,
        sp.joint_damping * jnp.ones(4),
    )
    q0 = sp.start_posture
    d0 = plant_lib.evaluate(m, plant_lib.initial_data(plant, q0, q0))
    # Cuffs are strapped at the start posture, so a misaligned shoulder pre-loads nothing.
    rest = tuple(
        d0.site_xmat[lay.site[e]].T @ (d0.site_xpos[lay.site[a]] - d0.site_xpos[lay.site[e]])
        for e, a in CUFFS
    )
    start = d0.site_xpos[lay.site["arm_pointer"]]
    target = start + sc.target
    plan_key, noise_key = jax.random.split(jax.random.PRNGKey(sc.seed))
    plan = subj.draw_plan(sp, start, target, plan_key)
    return _Reach(
        model=m,
        d0=d0,
        P=controller.projector(sc.field.C),
        cuff_rest=rest,
        start=start,
        target=target,
        plan=plan,
        window=plan.duration + cfg.reach_margin,
        noise_key=noise_key,
    )


def _exo(plant: Plant, r: _Reach, d, estimator, sc: Scenario):
    """Encoders and velocity estimate, the field, compensation, motor, friction, end stops.

    Returns ``(tau_exo, tau_c, tau_m, capped, estimate)``: the exo's joint torque
    before the cuffs [N m], the field's and the motor's, whether alpha was capped.
    """
    lay, pp, fp, dt = plant.layout, sc.plant, sc.field, plant.dt
    q_e, v_e = d.qpos[lay.exo_qpos], d.qvel[lay.exo_dof]
    est = exo_loop.estimate_velocity(
        estimator, q_e, pp.encoder_resolution, pp.velocity_filter_hz, dt
    )
    tau_c, capped = controller.projected_field_torque(est.qdot, r.P, fp.k, fp.eps, fp.alpha_max)
    tau_g, tau_f = exo_loop.compensation(
        plant_lib.exo_gravity_torque(r.model, d, lay),
        est.qdot,
        pp.exo_damping,
        pp.gravity_id_error,
        pp.friction_id_error,
    )
    tau_m = exo_loop.motor_torque(tau_g, tau_f, tau_c, pp.torque_limit)
    tau_exo = (
        tau_m
        + plant_lib.dry_friction_torque(v_e, pp.dry_friction, pp.dry_friction_speed)
        + soft_limit_torque(
            q_e, plant.exo_range[:, 0], plant.exo_range[:, 1], pp.limit_stiffness, pp.limit_width
        )
    )
    return tau_exo, tau_c, tau_m, capped, est


def _cuffs(plant: Plant, r: _Reach, d, tau_exo, pp: PlantParams):
    """Cuff spring-dampers: ``(tau_arm_cuffs, tau_exo, forces)``, forces on the arm [N]."""
    lay = plant.layout
    v_a, v_e = d.qvel[lay.arm_dof], d.qvel[lay.exo_dof]
    tau_arm = jnp.zeros(4, d.qpos.dtype)
    forces = []
    for (exo_site, arm_site), r0 in zip(CUFFS, r.cuff_rest):
        p_exo = d.site_xpos[lay.site[exo_site]] + d.site_xmat[lay.site[exo_site]] @ r0
        J_exo = plant_lib.site_jacobian(plant, d, exo_site, p_exo)
        p_arm = d.site_xpos[lay.site[arm_site]]
        J_arm = plant_lib.site_jacobian(plant, d, arm_site)
        f = plant_lib.cuff_force(
            p_arm, J_arm @ v_a, p_exo, J_exo @ v_e, pp.cuff_stiffness, pp.cuff_damping
        )
        tau_arm = tau_arm + J_arm.T @ f
        tau_exo = tau_exo - J_exo.T @ f
        forces.append(f)
    return tau_arm, tau_exo, forces


def _arm_state(plant: Plant, r: _Reach, d) -> subj.ArmState:
    """What the subject's controller acts on: the arm's state, Jacobian and inertias."""
    lay = plant.layout
    M = plant_lib.mass_matrix(r.model, d)
    return subj.ArmState(
        q=d.qpos[lay.arm_qpos],
        qdot=d.qvel[lay.arm_dof],
        hand=d.site_xpos[lay.site["arm_pointer"]],
        jacobian=plant_lib.site_jacobian(plant, d, "arm_pointer"),
        inertia=M[lay.arm_dof][:, lay.arm_dof],
        exo_inertia=M[lay.exo_dof][:, lay.exo_dof],
        bias=d.qfrc_bias[lay.arm_dof],
    )


def _integrate(plant: Plant, r: _Reach, d, c: "_Carry", tau_exo, tau_arm, cfg: SimConfig):
    """One semi-implicit Euler step; a rollout that leaves the plausible range is frozen.

    Returns ``(qpos, qvel, bad)``: the next state (the last finite one once
    diverged, so NaN never propagates) and whether this step diverged.
    """
    lay = plant.layout
    qfrc = jnp.zeros(lay.nv, d.qpos.dtype).at[lay.exo_dof].set(tau_exo).at[lay.arm_dof].set(tau_arm)
    d_next = plant_lib.advance(r.model, d, qfrc)
    qpos, qvel = d_next.qpos, d_next.qvel
    bad = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))) | (
        jnp.max(jnp.abs(qvel)) > cfg.max_joint_speed
    )
    frozen = c.sums.diverged | bad
    return jnp.where(frozen, c.qpos, qpos), jnp.where(frozen, c.qvel, qvel), bad


def _accumulate(
    s: ReachSums,
    *,
    w,
    t,
    step,
    dt,
    v_e,
    est_qdot,
    tau_c,
    tau_h,
    forces,
    hand,
    speed,
    x_plan,
    capped,
    bad,
    P,
    fp,
    cfg,
) -> ReachSums:
    """The reaching phase's reductions after one step (``w``: 1 inside it, else 0)."""
    power = controller.field_power(tau_c, v_e)
    moving = (speed > cfg.speed_threshold) & ~s.diverged
    return ReachSums(
        steps=s.steps + w,
        energy=s.energy + w * power * dt,
        energy_measured=s.energy_measured + w * controller.field_power(tau_c, est_qdot) * dt,
        violation_sq=s.violation_sq + w * jnp.sum((P @ v_e) ** 2),
        speed_sq=s.speed_sq + w * jnp.sum(v_e**2),
        qdot_sum=s.qdot_sum + w * v_e,
        qdot_outer=s.qdot_outer + w * jnp.outer(v_e, v_e),
        cuff_upper=s.cuff_upper + w * safe_norm(forces[0]),
        cuff_wrist=s.cuff_wrist + w * safe_norm(forces[1]),
        effort=s.effort + w * jnp.sum(tau_h**2) * dt,
        plan_dev_sq=s.plan_dev_sq + w * jnp.sum((hand - x_plan) ** 2),
        capped_steps=s.capped_steps + w * (capped & (fp.k > 0)),
        peak_speed=jnp.where(s.diverged, s.peak_speed, jnp.maximum(s.peak_speed, speed)),
        onset_time=jnp.where(moving & (s.onset_time < 0), t, s.onset_time),
        last_moving_time=jnp.where(moving, t, s.last_moving_time),
        end_position=jnp.where(moving, hand, s.end_position),
        diverged=s.diverged | bad,
        diverged_step=jnp.where(bad & ~s.diverged, step, s.diverged_step),
    )


def _initial_sums(dtype, start) -> ReachSums:
    zero = jnp.zeros((), dtype)
    return ReachSums(
        steps=zero,
        energy=zero,
        energy_measured=zero,
        violation_sq=zero,
        speed_sq=zero,
        qdot_sum=jnp.zeros(4, dtype),
        qdot_outer=jnp.zeros((4, 4), dtype),
        cuff_upper=zero,
        cuff_wrist=zero,
        effort=zero,
        plan_dev_sq=zero,
        capped_steps=zero,
        peak_speed=zero,
        onset_time=-jnp.ones((), dtype),
        last_moving_time=-jnp.ones((), dtype),
        end_position=start,
        diverged=jnp.zeros((), bool),
        diverged_step=-jnp.ones((), jnp.int32),
    )


def _rollout(plant: Plant, cfg: SimConfig, sc: Scenario) -> Outcome:
    dt = plant.dt
    n_steps = cfg.steps(dt)
    lay = plant.layout
    pp, sp = sc.plant, sc.subject
    r = _reach(plant, cfg, sc)

    def control_step(c: _Carry, _):
        d = plant_lib.evaluate(r.model, plant.data.replace(qpos=c.qpos, qvel=c.qvel))
        t = c.step * dt
        in_reach = (t < r.window) & ~c.sums.diverged
        tau_exo, tau_c, tau_m, capped, est = _exo(plant, r, d, c.estimator, sc)
        tau_arm_cuffs, tau_exo, forces = _cuffs(plant, r, d, tau_exo, pp)
        arm = _arm_state(plant, r, d)
        tau_h, subject_state = subj.muscle_torque(
            sp, r.plan, c.subject, arm, t, c.step, r.noise_key, dt
        )
        tau_arm = (
            tau_h
            + tau_arm_cuffs
            + soft_limit_torque(
                arm.q,
                plant.arm_range[:, 0],
                plant.arm_range[:, 1],
                pp.limit_stiffness,
                pp.limit_width,
            )
        )
        qpos, qvel, bad = _integrate(plant, r, d, c, tau_exo, tau_arm, cfg)

        v_e = d.qvel[lay.exo_dof]
        hand_vel = arm.jacobian @ arm.qdot
        x_plan, _, _ = subj.min_jerk(r.plan, t)
        sums = _accumulate(
            c.sums,
            w=in_reach.astype(d.qpos.dtype),
            t=t,
            step=c.step,
            dt=dt,
            v_e=v_e,
            est_qdot=est.qdot,
            tau_c=tau_c,
            tau_h=tau_h,
            forces=forces,
            hand=arm.hand,
            speed=safe_norm(hand_vel),
            x_plan=x_plan,
            capped=capped,
            bad=bad,
            P=r.P,
            fp=sc.field,
            cfg=cfg,
        )
        out = arm.hand
        if cfg.record:
            trace = Trace(
                q=d.qpos[lay.exo_qpos],
                qdot=v_e,
                qdot_est=est.qdot,
                tau_c=tau_c,
                tau_m=tau_m,
                tau_h=tau_h,
                arm_q=arm.q,
                arm_qdot=arm.qdot,
                hand_vel=hand_vel,
                wrist=d.site_xpos[lay.site["arm_wrist"]],
                plan=x_plan,
                cuff_force_upper=forces[0],
                cuff_force_wrist=forces[1],
                power=controller.field_power(tau_c, v_e),
            )
            out = (arm.hand, trace)
        carry = _Carry(
            qpos=qpos, qvel=qvel, estimator=est, subject=subject_state, sums=sums, step=c.step + 1
        )
        return carry, out

    @jax.checkpoint
    def sample(c: _Carry, _):
        c, outs = jax.lax.scan(control_step, c, None, length=cfg.decimation, unroll=cfg.unroll)
        return c, jax.tree_util.tree_map(lambda x: x[0], outs)

    q0 = sp.start_posture
    J0 = plant_lib.site_jacobian(plant, r.d0, "arm_pointer")
    carry = _Carry(
        qpos=r.d0.qpos,
        qvel=r.d0.qvel,
        estimator=exo_loop.initial_estimator(q0, pp.encoder_resolution),
        subject=subj.initial_state(J0, cfg.delay_buffer(dt)),
        sums=_initial_sums(r.d0.qpos.dtype, r.start),
        step=jnp.zeros((), jnp.int32),
    )
    carry, outs = jax.lax.scan(sample, carry, None, length=n_steps // cfg.decimation)
    hand, trace = outs if cfg.record else (outs, None)
    return Outcome(
        sums=carry.sums,
        hand=hand,
        start=r.start,
        target=r.target,
        reach_window=r.window,
        trace=trace,
    )


def make_scenario(
    plant: Plant,
    *,
    k=FIELD_DEFAULTS.k,
    eps=FIELD_DEFAULTS.eps,
    C=FIELD_DEFAULTS.C,
    alpha_max=FIELD_DEFAULTS.alpha_max,
    subject: SubjectParams | None = None,
    plant_params: PlantParams | None = None,
    target=subj.PAPER_TARGET,
    seed=0,
) -> Scenario:
    """A ``Scenario`` of arrays in JAX's default float type, from defaults and overrides.

    The defaults are the seed's protocol: healthy subject, the seed's start point
    and target, C = [0 0.75 0 1], k = 0 (transparent).
    """
    floats = jnp.result_type(float)

    def arrays(params):  # field by field: a list value is one array, not a pytree
        return type(params)(*(jnp.asarray(v, floats) for v in params))

    return Scenario(
        field=arrays(FieldParams(k=k, eps=eps, C=C, alpha_max=alpha_max)),
        subject=arrays(subject if subject is not None else subj.healthy()),
        plant=arrays(plant_params if plant_params is not None else plant.defaults),
        target=jnp.asarray(target, floats),
        seed=jnp.asarray(seed, jnp.uint32),
    )

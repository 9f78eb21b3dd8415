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

from absynth.sim import anthropometry, controller, exo_loop
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.controller import FieldParams
from absynth.sim.numerics import safe_norm, soft_limit_torque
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


def _rollout(plant: Plant, cfg: SimConfig, sc: Scenario) -> Outcome:
    dt = plant.dt
    n_steps = cfg.steps(dt)
    lay = plant.layout
    pp, sp, fp = sc.plant, sc.subject, sc.field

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
    dtype = d0.qpos.dtype

    # Per-rollout constants: projector, cuff rest offsets (cuffs are strapped at
    # the start posture, so a misaligned shoulder pre-loads nothing), the plan.
    P = controller.projector(fp.C)
    cuffs = (("exo_cuff_upper", "arm_cuff_upper"), ("exo_cuff_wrist", "arm_cuff_wrist"))
    rest = [
        d0.site_xmat[lay.site[e]].T @ (d0.site_xpos[lay.site[a]] - d0.site_xpos[lay.site[e]])
        for e, a in cuffs
    ]
    start = d0.site_xpos[lay.site["arm_pointer"]]
    target = start + sc.target
    key = jax.random.PRNGKey(sc.seed)
    plan_key, noise_key = jax.random.split(key)
    plan = subj.draw_plan(sp, start, target, plan_key)
    window = plan.duration + cfg.reach_margin
    J0 = plant_lib.site_jacobian(plant, d0, "arm_pointer")

    def control_step(c: _Carry, _):
        d = plant_lib.evaluate(m, plant.data.replace(qpos=c.qpos, qvel=c.qvel))
        t = c.step * dt
        in_reach = (t < window) & ~c.sums.diverged

        # Exo: sensors, field, compensation, motor.
        q_e, v_e = d.qpos[lay.exo_qpos], d.qvel[lay.exo_dof]
        est = exo_loop.estimate_velocity(
            c.estimator, q_e, pp.encoder_resolution, pp.velocity_filter_hz, dt
        )
        tau_c, capped = controller.projected_field_torque(est.qdot, P, fp.k, fp.eps, fp.alpha_max)
        tau_g, tau_f = exo_loop.compensation(
            plant_lib.exo_gravity_torque(m, d, lay),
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
                q_e,
                plant.exo_range[:, 0],
                plant.exo_range[:, 1],
                pp.limit_stiffness,
                pp.limit_width,
            )
        )

        # Cuffs.
        q_a, v_a = d.qpos[lay.arm_qpos], d.qvel[lay.arm_dof]
        tau_arm_cuffs = jnp.zeros(4, dtype)
        forces = []
        for (exo_site, arm_site), r0 in zip(cuffs, rest):
            p_exo = d.site_xpos[lay.site[exo_site]] + d.site_xmat[lay.site[exo_site]] @ r0
            J_exo = plant_lib.site_jacobian(plant, d, exo_site, p_exo)
            p_arm = d.site_xpos[lay.site[arm_site]]
            J_arm = plant_lib.site_jacobian(plant, d, arm_site)
            f = plant_lib.cuff_force(
                p_arm, J_arm @ v_a, p_exo, J_exo @ v_e, pp.cuff_stiffness, pp.cuff_damping
            )
            tau_arm_cuffs = tau_arm_cuffs + J_arm.T @ f
            tau_exo = tau_exo - J_exo.T @ f
            forces.append(f)

        # Subject.
        M = plant_lib.mass_matrix(m, d)
        arm = subj.ArmState(
            q=q_a,
            qdot=v_a,
            hand=d.site_xpos[lay.site["arm_pointer"]],
            jacobian=plant_lib.site_jacobian(plant, d, "arm_pointer"),
            inertia=M[lay.arm_dof][:, lay.arm_dof],
            exo_inertia=M[lay.exo_dof][:, lay.exo_dof],
            bias=d.qfrc_bias[lay.arm_dof],
        )
        tau_h, subject_state = subj.muscle_torque(
            sp, plan, c.subject, arm, t, c.step, noise_key, dt
        )
        tau_arm = (
            tau_h
            + tau_arm_cuffs
            + soft_limit_torque(
                q_a,
                plant.arm_range[:, 0],
                plant.arm_range[:, 1],
                pp.limit_stiffness,
                pp.limit_width,
            )
        )

        qfrc = jnp.zeros(lay.nv, dtype).at[lay.exo_dof].set(tau_exo).at[lay.arm_dof].set(tau_arm)
        d_next = plant_lib.advance(m, d, qfrc)
        qpos, qvel = d_next.qpos, d_next.qvel

        bad = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))) | (
            jnp.max(jnp.abs(qvel)) > cfg.max_joint_speed
        )
        newly = bad & ~c.sums.diverged
        # Freeze a diverged rollout at its last finite state: NaN never propagates.
        frozen = c.sums.diverged | bad
        qpos, qvel = jnp.where(frozen, c.qpos, qpos), jnp.where(frozen, c.qvel, qvel)

        hand_vel = arm.jacobian @ v_a
        speed = safe_norm(hand_vel)
        x_plan, _, _ = subj.min_jerk(plan, t)
        power = controller.field_power(tau_c, v_e)
        w = in_reach.astype(dtype)
        moving = (speed > cfg.speed_threshold) & ~c.sums.diverged
        s = c.sums
        sums = ReachSums(
            steps=s.steps + w,
            energy=s.energy + w * power * dt,
            energy_measured=s.energy_measured + w * controller.field_power(tau_c, est.qdot) * dt,
            violation_sq=s.violation_sq + w * jnp.sum((P @ v_e) ** 2),
            speed_sq=s.speed_sq + w * jnp.sum(v_e**2),
            qdot_sum=s.qdot_sum + w * v_e,
            qdot_outer=s.qdot_outer + w * jnp.outer(v_e, v_e),
            cuff_upper=s.cuff_upper + w * safe_norm(forces[0]),
            cuff_wrist=s.cuff_wrist + w * safe_norm(forces[1]),
            effort=s.effort + w * jnp.sum(tau_h**2) * dt,
            plan_dev_sq=s.plan_dev_sq + w * jnp.sum((arm.hand - x_plan) ** 2),
            capped_steps=s.capped_steps + w * (capped & (fp.k > 0)),
            peak_speed=jnp.where(c.sums.diverged, s.peak_speed, jnp.maximum(s.peak_speed, speed)),
            onset_time=jnp.where(moving & (s.onset_time < 0), t, s.onset_time),
            last_moving_time=jnp.where(moving, t, s.last_moving_time),
            end_position=jnp.where(moving, arm.hand, s.end_position),
            diverged=s.diverged | bad,
            diverged_step=jnp.where(newly, c.step, s.diverged_step),
        )
        out = arm.hand
        if cfg.record:
            out = (
                arm.hand,
                Trace(
                    q=q_e,
                    qdot=v_e,
                    qdot_est=est.qdot,
                    tau_c=tau_c,
                    tau_m=tau_m,
                    tau_h=tau_h,
                    arm_q=q_a,
                    arm_qdot=v_a,
                    hand_vel=hand_vel,
                    wrist=d.site_xpos[lay.site["arm_wrist"]],
                    plan=x_plan,
                    cuff_force_upper=forces[0],
                    cuff_force_wrist=forces[1],
                    power=power,
                ),
            )
        carry = _Carry(
            qpos=qpos, qvel=qvel, estimator=est, subject=subject_state, sums=sums, step=c.step + 1
        )
        return carry, out

    @jax.checkpoint
    def sample(c: _Carry, _):
        c, outs = jax.lax.scan(control_step, c, None, length=cfg.decimation, unroll=cfg.unroll)
        return c, jax.tree_util.tree_map(lambda x: x[0], outs)

    zero = jnp.zeros((), dtype)
    carry = _Carry(
        qpos=d0.qpos,
        qvel=d0.qvel,
        estimator=exo_loop.initial_estimator(q0, pp.encoder_resolution),
        subject=subj.initial_state(J0, cfg.delay_buffer(dt)),
        sums=ReachSums(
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
        ),
        step=jnp.zeros((), jnp.int32),
    )
    carry, outs = jax.lax.scan(sample, carry, None, length=n_steps // cfg.decimation)
    hand, trace = outs if cfg.record else (outs, None)
    return Outcome(
        sums=carry.sums, hand=hand, start=start, target=target, reach_window=window, trace=trace
    )


def make_scenario(
    plant: Plant,
    *,
    k=0.0,
    eps=0.0,
    C=subj.SEED_NATURAL_SYNERGY[None],
    alpha_max=controller.ALPHA_MAX,
    subject: SubjectParams | None = None,
    plant_params: PlantParams | None = None,
    target=subj.SEED_TARGET,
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

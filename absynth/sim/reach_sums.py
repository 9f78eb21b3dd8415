"""What a reach accumulates as it runs: its ``ReachSums`` after each control step (the
reaching phase's energy, residual, forces, speeds, onset and stop, what the subject
felt and expected), their start, one 100 Hz ``Trace`` sample, and the reaching
window they are taken over.
"""

import jax.numpy as jnp

from absynth.sim import controller, learning, reach_plan
from absynth.sim.numerics import safe_norm
from absynth.sim.plant import Plant
from absynth.sim.types import (  # noqa: F401 - the rollout's types are its API
    SIM_INFO,
    TRACE_UNITS,
    Outcome,
    ReachSums,
    Scenario,
    SimConfig,
    Trace,
)


def accumulate(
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
    arm_qdot,
    intent,
    felt,
    capped,
    bad,
    P,
    fp,
    cfg,
    tau_c_before,
) -> ReachSums:
    """The reaching phase's reductions after one step (``w``: 1 inside it, else 0)."""
    power = controller.field_power(tau_c, v_e)
    moving = (speed > cfg.speed_threshold) & ~s.diverged
    # The seed's subject "marks a clear stop": the reach ends when the speed, having
    # risen above twice the threshold, first falls below it; later corrections in the
    # hold are not part of the movement.
    reaching = (s.stop_time < 0) & ~s.diverged
    stops = reaching & (s.peak_speed > 2.0 * cfg.speed_threshold) & ~moving
    # Each crossing's time, linear between this step's speed and the last one's: a
    # movement time exact to well under a step, and differentiable in the parameters.
    thr = cfg.speed_threshold
    rise = jnp.clip((speed - thr) / jnp.maximum(speed - s.last_speed, 1e-9), 0.0, 1.0)
    fall = jnp.clip((thr - speed) / jnp.maximum(s.last_speed - speed, 1e-9), 0.0, 1.0)
    psi = reach_plan.speed_profile(intent.phase)
    phi = intent.features
    surprise = felt - intent.expected
    done = (intent.phase >= 1.0) & (s.phase_end < 0)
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
        plan_dev_sq=s.plan_dev_sq + w * jnp.sum((hand - intent.reference) ** 2),
        capped_steps=s.capped_steps + w * (capped & (fp.k > 0)),
        peak_speed=jnp.where(s.diverged, s.peak_speed, jnp.maximum(s.peak_speed, speed)),
        onset_time=jnp.where(moving & (s.onset_time < 0), t - rise * dt, s.onset_time),
        stop_time=jnp.where(stops, t - fall * dt, s.stop_time),
        end_position=jnp.where(reaching, hand, s.end_position),
        diverged=s.diverged | bad,
        diverged_step=jnp.where(bad & ~s.diverged, step, s.diverged_step),
        felt=s.felt + w * psi * jnp.dot(intent.null, felt) * dt,
        expected=s.expected + w * psi * jnp.dot(intent.null, intent.expected) * dt,
        felt_basis=s.felt_basis + w * psi**2 * dt,
        device_gram=s.device_gram + w * jnp.outer(phi, phi) * dt,
        device_cross=s.device_cross + w * jnp.outer(phi, felt) * dt,
        device_error_sq=s.device_error_sq + w * jnp.sum(surprise**2) * dt,
        arm_second_moment=s.arm_second_moment + w * jnp.outer(arm_qdot, arm_qdot) * dt,
        phase_end=jnp.where(done, t, s.phase_end),
        last_speed=jnp.where(s.diverged, s.last_speed, speed),
        # The field's step-to-step change against its size: a smooth field at the control
        # rate changes by ~(2 pi f dt) of itself per step, a discrete instability by ~2.
        field_sq=s.field_sq + w * jnp.sum(tau_c**2),
        field_jitter_sq=s.field_jitter_sq + w * (step > 0) * jnp.sum((tau_c - tau_c_before) ** 2),
    )


def initial_sums(dtype, start) -> ReachSums:
    zero, never = jnp.zeros((), dtype), -jnp.ones((), dtype)  # never: "not yet" for times
    return ReachSums(
        **dict.fromkeys(ReachSums._fields, zero)
        | {
            "qdot_sum": jnp.zeros(4, dtype),
            "qdot_outer": jnp.zeros((4, 4), dtype),
            "device_gram": jnp.zeros((learning.N_FEATURES,) * 2, dtype),
            "device_cross": jnp.zeros((learning.N_FEATURES, 4), dtype),
            "arm_second_moment": jnp.zeros((4, 4), dtype),
            "onset_time": never,
            "stop_time": never,
            "phase_end": never,
            "end_position": start,
            "diverged": jnp.zeros((), bool),
            "diverged_step": -jnp.ones((), jnp.int32),
        }
    )


def trace_sample(plant: Plant, d, arm, est, tau_c, tau_m, tau_h, forces, intent) -> Trace:
    lay = plant.layout
    v_e = d.qvel[lay.exo_dof]
    return Trace(
        q=d.qpos[lay.exo_qpos],
        qdot=v_e,
        qdot_est=est.qdot,
        tau_c=tau_c,
        tau_m=tau_m,
        tau_h=tau_h,
        arm_q=arm.q,
        arm_qdot=arm.qdot,
        hand_vel=arm.jacobian @ arm.qdot,
        wrist=d.site_xpos[lay.site["arm_wrist"]],
        plan=intent.reference,
        phase=intent.phase,
        tau_expected=intent.expected,
        cuff_force_upper=forces[0],
        cuff_force_wrist=forces[1],
        power=controller.field_power(tau_c, v_e),
    )


def reach_window(sums: ReachSums, duration, margin):
    """The reaching phase's length [s]: until the reference reached the aim, plus the
    margin (the whole simulated time where it never did)."""
    return jnp.where(sums.phase_end >= 0, sums.phase_end + margin, duration)

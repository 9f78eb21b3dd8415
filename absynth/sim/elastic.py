"""The elastic field the seed argues against (its eq. 3), and the reference it needs.

    tau_e = -k_p (q - q_ref(t)) - k_d (qdot - qdot_ref(t))

pulls the exo toward a posture trajectory fixed in advance, so it prescribes the hand's
path, which the constraint field avoids. The reference is built as the seed says one
would: interpolate the hand from the start point to the target along a minimum-jerk
path in the subject's planned movement time, and solve the inverse kinematics by
integrating ``J qdot = xdot, C qdot = 0`` (its eq. 1) from the start posture, the hand's
drift corrected as it goes (as ``study.analysis.reachability`` integrates the held
reach host-side, which checks beforehand that the reach exists). The robot reads its
own encoders and velocity estimate; it knows the reach's nominal target and duration,
not the trial's drawn aim or pace.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from absynth.sim import dynamics

REFERENCE_STEPS = 100  # forward-Euler steps of the reference over its duration
DRIFT_GAIN = 20.0  # [1/unit time] the hand's drift corrected while integrating


class Reference(NamedTuple):
    """The elastic law's posture trajectory: ``REFERENCE_STEPS + 1`` samples."""

    q: jax.Array  # (R + 1, 4) [rad], sample i at t = i * duration / R
    duration: jax.Array  # [s]


def reference(plant, model, links, cfg, C, q0, start, target, duration) -> Reference:
    """The posture trajectory from ``q0`` whose pointer follows the minimum-jerk path
    from ``start`` to ``target`` in ``duration`` while holding ``C qdot = 0`` (C's first
    row). Pure; traced once per rollout, before its loop."""
    c = C[0] / jnp.linalg.norm(C[0])
    h = 1.0 / REFERENCE_STEPS
    zero = jnp.zeros_like(plant.qpos0)

    def step(q, i):
        s = (i + 1) * h
        d = dynamics.evaluate(
            plant, model, dynamics.initial_qpos(plant, q, q), zero, cfg.dynamics, cfg.lanes, links
        )
        x = d.site_xpos[plant.layout.site["arm_pointer"]]
        J = dynamics.site_jacobian(plant, d, "arm_pointer")
        x_plan = start + (target - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        v_plan = (target - start) * (30 * s**2 - 60 * s**3 + 30 * s**4)
        A = jnp.concatenate([J, c[None]], axis=0)
        b = jnp.concatenate([v_plan + DRIFT_GAIN * (x_plan - x), jnp.zeros(1, q.dtype)])
        q_next = q + h * jnp.linalg.solve(A, b)
        return q_next, q_next

    _, qs = jax.lax.scan(step, q0, jnp.arange(REFERENCE_STEPS, dtype=q0.dtype))
    return Reference(q=jnp.concatenate([q0[None], qs]), duration=duration)


def at(ref: Reference, t):
    """``(q_ref, qdot_ref)`` at time ``t`` [s]: linear between samples, the last
    posture held (at rest) after ``duration``."""
    R = ref.q.shape[0] - 1
    u = jnp.clip(t / ref.duration, 0.0, 1.0) * R
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, R - 1)
    w = u - i
    q0, q1 = ref.q[i], ref.q[i + 1]
    qdot = jnp.where(t < ref.duration, (q1 - q0) * R / ref.duration, 0.0)
    return q0 + w * (q1 - q0), qdot


def field_torque(q, qdot, q_ref, qdot_ref, kp, kd):
    """``tau_e = -kp (q - q_ref) - kd (qdot - qdot_ref)`` [N m] (seed eq. 3 with its
    damping). Its power on ``qdot`` is ``tau_e . qdot``: no sign of its own, it feeds
    energy in wherever the reference leads the arm."""
    return -kp * (q - q_ref) - kd * (qdot - qdot_ref)

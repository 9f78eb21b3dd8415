"""A reach's plan: the minimum-jerk path from the start to an aim the subject draws
(Flash & Hogan 1985), its reference at a phase, and the bell-shaped speed profile
the subject's learning and probes are weighted by.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from absynth.sim.subject import SubjectParams


class ReachPlan(NamedTuple):
    """One trial's plan: min-jerk from ``start`` to ``aim``, intended in ``duration``."""

    start: jax.Array  # (3,) [m]
    aim: jax.Array  # (3,) [m]
    duration: jax.Array  # intended duration [s]


def draw_plan(subject: SubjectParams, start, target, key) -> ReachPlan:
    """The trial's plan, with duration and aim drawn from ``key``."""
    k_duration, k_aim = jax.random.split(key)
    z = jax.random.normal(k_duration, dtype=start.dtype)
    duration = subject.movement_time * jnp.exp(subject.duration_cv * z)
    aim = target + subject.aim_sd * jax.random.normal(k_aim, (3,), dtype=start.dtype)
    return ReachPlan(start=start, aim=aim, duration=duration)


def min_jerk_shape(s):
    """The min-jerk shape at phase s in [0, 1]: ``(sigma, dsigma/ds, d2sigma/ds2)``."""
    s = jnp.clip(s, 0.0, 1.0)
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )


def reference(plan: ReachPlan, phase, rate):
    """The hand reference at ``phase`` advancing at ``rate`` [1/s]: position [m],
    velocity [m/s], acceleration [m/s^2] (at a steady pace: the rate's own change is
    not planned for)."""
    shape, slope, curve = min_jerk_shape(phase)
    delta = plan.aim - plan.start
    moving = (phase > 0) & (phase < 1)
    return (
        plan.start + shape * delta,
        jnp.where(moving, slope * rate, 0.0) * delta,
        jnp.where(moving, curve * rate**2, 0.0) * delta,
    )


def min_jerk(plan: ReachPlan, t):
    """The plan's hand path at its intended pace: position, velocity, acceleration at t [s].

    Flash & Hogan's minimum-jerk reach in ``plan.duration``: what the subject
    intends, and what its reference follows when nothing holds the hand back.
    """
    phase = t / plan.duration
    moving = (t > 0) & (t < plan.duration)
    x, v, a = reference(plan, phase, 1.0 / plan.duration)
    return x, jnp.where(moving, 1.0, 0.0) * v, jnp.where(moving, 1.0, 0.0) * a


def speed_profile(phase):
    """The planned hand speed at ``phase``, normalised to 1 at its peak (min-jerk) [-]."""
    s = jnp.clip(phase, 0.0, 1.0)
    return 16.0 * s**2 * (1.0 - s) ** 2

"""ABLE's low-level loop at 1 kHz (seed sections II-B and III-A).

Encoders quantise the joint angles; the velocity is obtained by differentiating
the encoder signal and low-pass filtering it; the motor torque is

    tau_m = tau_g + tau_f + tau_c

with ``tau_g`` compensating the exo's weight from its *identified* gravity model,
``tau_f`` its *identified* viscous friction, and ``tau_c`` the commanded
(constraint-field) torque. The identification errors are parameters, dry
friction is not compensated at all, as the seed says of ABLE: "this compensation
is only partial". Motor torques saturate.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from absynth.sim.numerics import straight_through


class Estimator(NamedTuple):
    """Velocity estimator state: last encoder reading and filtered velocity."""

    q_measured: jax.Array  # (4,) [rad]
    qdot: jax.Array  # (4,) [rad/s]


def quantise(q, resolution):
    """Encoder reading of ``q`` [rad]; straight-through in gradient."""
    return straight_through(q, jnp.round(q / resolution) * resolution)


def initial_estimator(q, resolution) -> Estimator:
    """An estimator at rest at ``q``."""
    return Estimator(q_measured=quantise(q, resolution), qdot=jnp.zeros_like(q))


def estimate_velocity(est: Estimator, q, resolution, filter_hz, dt: float) -> Estimator:
    """One 1 kHz update: read the encoders, differentiate, first-order low-pass."""
    q_measured = quantise(q, resolution)
    raw = (q_measured - est.q_measured) / dt
    blend = 1.0 - jnp.exp(-2.0 * jnp.pi * filter_hz * dt)
    return Estimator(q_measured=q_measured, qdot=est.qdot + blend * (raw - est.qdot))


def compensation(gravity_torque, qdot_est, damping, gravity_id_error, friction_id_error):
    """Gravity and viscous-friction compensation from the identified model.

    Args:
      gravity_torque: (4,) true generalised gravity force on the exo [N m].
      qdot_est: (4,) estimated joint velocity [rad/s].
      damping: (4,) true viscous friction [N m s/rad].
      gravity_id_error: relative error of the identified gravity model [-].
      friction_id_error: relative error of the identified viscous friction [-].

    Returns:
      ``(tau_g, tau_f)`` [N m].
    """
    tau_g = -(1.0 + gravity_id_error) * gravity_torque
    tau_f = (1.0 + friction_id_error) * damping * qdot_est
    return tau_g, tau_f


def motor_torque(tau_g, tau_f, tau_c, limit):
    """``tau_m = tau_g + tau_f + tau_c`` (seed eq. 2), saturated at ``limit`` [N m]."""
    return jnp.clip(tau_g + tau_f + tau_c, -limit, limit)

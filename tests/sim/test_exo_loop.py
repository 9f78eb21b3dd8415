"""ABLE's low-level loop: encoders, the differentiated and filtered velocity, compensation."""

import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import exo_loop

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second


def test_encoders_quantise_to_their_resolution():
    q = jnp.array([0.123456, -0.5, 1e-6, 0.0])
    measured = exo_loop.quantise(q, 1e-3)
    np.testing.assert_allclose(measured, [0.123, -0.5, 0.0, 0.0], atol=1e-7)
    assert np.all(np.abs(measured - q) <= 0.5e-3 + 1e-9)


def test_the_filtered_velocity_of_a_ramp_converges_to_its_slope():
    dt, slope, filter_hz = 0.001, np.array([0.5, -1.0, 2.0, 0.0]), 50.0
    est = exo_loop.initial_estimator(jnp.zeros(4), 1e-6)
    for step in range(1, 301):  # 0.3 s = 15 filter time constants
        est = exo_loop.estimate_velocity(est, jnp.asarray(slope * step * dt), 1e-6, filter_hz, dt)
    np.testing.assert_allclose(est.qdot, slope, atol=2e-3)


def test_the_filter_lags_as_a_first_order_low_pass():
    # One step of a unit velocity from rest: the estimate moves by 1 - exp(-2 pi f dt).
    dt, filter_hz = 0.001, 50.0
    est = exo_loop.initial_estimator(jnp.zeros(4), 1e-9)
    est = exo_loop.estimate_velocity(est, jnp.full(4, dt), 1e-9, filter_hz, dt)
    np.testing.assert_allclose(est.qdot, 1 - np.exp(-2 * np.pi * filter_hz * dt), rtol=1e-3)


def test_compensation_is_the_identified_model_and_the_motor_saturates():
    gravity = jnp.array([1.0, -2.0, 3.0, 0.5])
    qdot = jnp.array([0.1, 0.2, -0.3, 0.0])
    damping = jnp.array([0.5, 0.5, 1.0, 0.2])
    tau_g, tau_f = exo_loop.compensation(gravity, qdot, damping, 0.05, -0.2)
    np.testing.assert_allclose(tau_g, -1.05 * gravity, rtol=1e-6)
    np.testing.assert_allclose(tau_f, 0.8 * damping * qdot, rtol=1e-6)
    limit = jnp.full(4, 2.0)
    tau = exo_loop.motor_torque(tau_g, tau_f, jnp.zeros(4), limit)
    assert np.all(np.abs(tau) <= 2.0) and float(tau[2]) == -2.0

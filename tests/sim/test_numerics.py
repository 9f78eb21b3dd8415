"""Safe arithmetic: the values it must give, and finite gradients at its singular points."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim.numerics import det3, safe_div, safe_norm, safe_sqrt, spd_solve, straight_through

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second


def test_safe_div_divides_and_fills_with_finite_gradients_at_zero():
    assert float(safe_div(3.0, 2.0)) == 1.5
    assert float(safe_div(3.0, 0.0, fill=-1.0)) == -1.0
    g_num, g_den = jax.grad(safe_div, argnums=(0, 1))(3.0, 0.0)
    assert float(g_num) == 0.0 and float(g_den) == 0.0
    g_num, g_den = jax.grad(safe_div, argnums=(0, 1))(3.0, 2.0)
    np.testing.assert_allclose([g_num, g_den], [0.5, -0.75])


def test_safe_norm_is_the_norm_with_a_zero_gradient_at_zero():
    x = jnp.array([3.0, 4.0])
    assert float(safe_norm(x)) == 5.0
    np.testing.assert_allclose(jax.grad(safe_norm)(x), [0.6, 0.8], rtol=1e-6)
    g = jax.grad(safe_norm)(jnp.zeros(3))
    assert np.all(np.isfinite(g)) and np.all(g == 0)


def test_straight_through_is_the_processed_value_with_an_identity_gradient():
    def f(x):
        return straight_through(x, jnp.round(x))

    assert float(f(2.3)) == 2.0
    assert float(jax.grad(f)(2.3)) == 1.0


def test_det3_and_spd_solve_against_numpy():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 3))
    np.testing.assert_allclose(det3(a, b, c), np.linalg.det(np.stack([a, b, c], 1)), rtol=1e-5)
    M = rng.normal(size=(4, 4))
    A = M @ M.T + 4 * np.eye(4)
    rhs = rng.normal(size=4)
    np.testing.assert_allclose(spd_solve(A, rhs), np.linalg.solve(A, rhs), rtol=1e-5)


def test_safe_sqrt_is_the_root_with_a_zero_gradient_at_zero():
    assert float(safe_sqrt(jnp.float32(6.25))) == 2.5
    np.testing.assert_allclose(jax.grad(safe_sqrt)(jnp.float32(4.0)), 0.25, rtol=1e-6)
    assert float(jax.grad(safe_sqrt)(jnp.float32(0.0))) == 0.0  # sqrt's is infinite

"""Safe arithmetic: the values it must give, and finite gradients at its singular points."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth import jaxenv
from absynth.sim import numerics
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


def _small_algebra(A, B, x, y, z, bools):
    """Every small-algebra helper on (4, 4), (4, 3), (4,), (4,), (3,) and (8,) bool inputs."""
    n = numerics
    return {
        "vdot": n.vdot(x, y),
        "sumsq": n.sumsq(x),
        "matvec": n.matvec(A, x),
        "rmatvec": n.rmatvec(B, x),
        "matmul": n.matmul(A, B),
        "take_run": n.take(A, np.array([1, 2, 3]), axis=1),
        "take_scattered": n.take(x, np.array([3, 0, 2])),
        "take_rows": n.take(A, np.array([2, 0])),
        "amax": n.amax(jnp.abs(A)),
        "all_true": n.all_true(bools),
        "det3": det3(B[0], B[1], z),
        "safe_norm": safe_norm(B),
        "safe_norm_keepdims": safe_norm(x, keepdims=True),
    }


def _inputs():
    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 3))
    x, y, z = rng.normal(size=4), rng.normal(size=4), rng.normal(size=3)
    return A, B, x, y, z, np.array([True] * 7 + [False])


def test_the_gpu_form_of_the_small_algebra_is_the_array_algebra(monkeypatch):
    """Traced for a GPU the helpers are sums of products; they give numpy's values, and
    their program has no dot, reduction or gather left (each would be a kernel)."""
    inputs = _inputs()
    A, B, x, y, z, bools = inputs
    expected = {
        "vdot": x @ y,
        "sumsq": x @ x,
        "matvec": A @ x,
        "rmatvec": B.T @ x,
        "matmul": A @ B,
        "take_run": A[:, 1:4],
        "take_scattered": x[[3, 0, 2]],
        "take_rows": A[[2, 0]],
        "amax": np.abs(A).max(),
        "all_true": False,
        "det3": np.linalg.det(np.stack([B[0], B[1], z], 1)),
        "safe_norm": np.linalg.norm(B, axis=-1),
        "safe_norm_keepdims": np.linalg.norm(x, keepdims=True),
    }
    cpu = _small_algebra(*inputs)
    monkeypatch.setattr(jaxenv, "compute_platform", lambda: "gpu")
    assert numerics.written_out()
    with jax.enable_x64(True):
        gpu = _small_algebra(*inputs)
        jaxpr = jax.make_jaxpr(_small_algebra)(*inputs)
    for name, want in expected.items():
        np.testing.assert_allclose(gpu[name], want, rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(cpu[name], want, rtol=1e-5, atol=1e-6, err_msg=name)
    kernels = ("dot_general", "reduce_sum", "reduce_max", "reduce_and", "gather", "argmax")
    left = [k for k in kernels if re.search(rf"\b{k}\[", str(jaxpr))]  # nested jaxprs too
    assert not left, f"the GPU form still has {left}"


def test_the_cpu_form_of_the_small_algebra_is_the_array_operation():
    """On a CPU the helpers are the operations they name: a dot stays a dot (the same bits
    at any batch size, tests/study/test_sweep.py)."""
    assert not numerics.written_out()
    jaxpr = jax.make_jaxpr(_small_algebra)(*_inputs())
    for k in ("dot_general", "reduce_sum", "gather"):
        assert re.search(rf"\b{k}\[", str(jaxpr)), k

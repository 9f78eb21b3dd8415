"""The chain's small algebra in scalars: numpy's answers, and the model's constant
zeros and ones gone from what is traced."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from absynth.sim import scalars as s

pytestmark = pytest.mark.quick

RNG = np.random.default_rng(3)


def _v(x):
    return tuple(jnp.float32(e) for e in x)


def test_the_algebra_is_numpys():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    A, B = RNG.normal(size=(3, 3)), RNG.normal(size=(3, 3))
    rows = lambda R: tuple(_v(r) for r in R)  # noqa: E731
    np.testing.assert_allclose(np.array(s.cross(_v(a), _v(b)), float), np.cross(a, b), rtol=1e-5)
    np.testing.assert_allclose(float(s.dot(_v(a), _v(b))), a @ b, rtol=1e-5)
    np.testing.assert_allclose(np.array(s.apply(rows(A), _v(a)), float), A @ a, rtol=1e-5)
    np.testing.assert_allclose(np.array(s.mul(rows(A), rows(B)), float), A @ B, rtol=1e-5)
    np.testing.assert_allclose(np.array(s.vsum([_v(a), _v(b)]), float), a + b, rtol=1e-6)


def test_constant_zeros_and_ones_are_dropped_while_tracing():
    x = jnp.float32(2.0)
    assert s.times(0.0, x) == 0.0 and isinstance(s.times(0.0, x), float)
    assert s.times(1.0, x) is x and s.plus(0.0, x) is x and s.minus(x, 0.0) is x
    # A rotation about z leaves its z row and column constant.
    R = s.rotation((0.0, 0.0, 1.0), x, x)
    assert R[2] == (0.0, 0.0, 1.0) and R[0][2] == 0.0 and R[1][2] == 0.0


def test_rotations_are_mujocos():
    axis = RNG.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = 0.7
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis, angle)
    expected = np.zeros(9)
    mujoco.mju_quat2Mat(expected, quat)
    R = s.rotation(tuple(axis), jnp.float32(np.cos(angle)), jnp.float32(np.sin(angle)))
    np.testing.assert_allclose(np.array(R, float), expected.reshape(3, 3), atol=1e-6)
    np.testing.assert_array_equal(np.array(s.constant_rotation(quat)), expected.reshape(3, 3))

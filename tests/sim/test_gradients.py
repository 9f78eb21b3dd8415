"""Autodiff through the closed-loop rollout against central finite differences (float64)."""

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import metrics, rollout
from absynth.sim import plant as plant_lib

# A short reach keeps the compile of the reverse pass small; float64 makes the
# finite differences trustworthy. The encoder quantum is made negligible: a
# quantiser is piecewise constant, and straight-through gradients are exact only
# for the unquantised signal.
DURATION = 0.3
FD_STEP = 1e-5
GRAD_RTOL = 2e-4


@pytest.fixture(scope="module")
def problem():
    with jax.enable_x64(True):
        p = plant_lib.build_plant()
        cfg = rollout.SimConfig(duration=DURATION, reach_margin=0.0)
        fine = p.defaults._replace(encoder_resolution=1e-12)
        base = rollout.make_scenario(
            p, k=1.0, eps=0.5, C=jnp.array([[0.0, 1.0, 0.0, 3.0]]), plant_params=fine, seed=5
        )

        def loss(k, eps, C, ref_hand, remat=False):
            """The loss, and the hand path it came with."""
            sc = base._replace(field=base.field._replace(k=k, eps=eps, C=C))
            c = dataclasses.replace(cfg, remat=remat)
            out = rollout.rollout(p, c, sc)
            m = metrics.reach_metrics(out, ref_hand, c, p.dt)
            return 1e4 * m["hand_path_dev_rms"] ** 2 - 10.0 * m["mean_power"], out.hand

        # Two compiled programs, as absynth tune takes them: reverse mode through
        # rematerialised samples (its value serves the finite differences), and one
        # forward-mode Jacobian in (k, eps), whose hand path at k = 0 is the reference.
        reverse = jax.jit(
            jax.value_and_grad(partial(loss, remat=True), argnums=(0, 1, 2), has_aux=True)
        )
        forward = jax.jit(jax.jacfwd(lambda x, C, r: loss(x[0], x[1], C, r), has_aux=True))
        field = base.field
        _, ref_hand = forward(
            jnp.stack([0.0 * field.k, field.eps]),
            field.C,
            jnp.zeros((cfg.steps(p.dt) // cfg.decimation, 3)),
        )
        yield reverse, forward, field, ref_hand


def _central(f, x, h=FD_STEP):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_reverse_and_forward_gradients_match_finite_differences(problem):
    reverse, forward, field, ref = problem
    with jax.enable_x64(True):
        k, eps, C = field.k, field.eps, field.C
        (value, _), (g_k, g_eps, g_C) = reverse(k, eps, C, ref)
        assert np.isfinite(value) and float(value) > 0

        def loss(k, eps, C):
            return reverse(k, eps, C, ref)[0][0]

        fd_k = _central(lambda x: loss(x, eps, C), k)
        fd_eps = _central(lambda x: loss(k, x, C), eps)
        fd_C = _central(lambda x: loss(k, eps, C.at[0, 3].set(x)), C[0, 3])
        np.testing.assert_allclose(g_k, fd_k, rtol=GRAD_RTOL, err_msg="dL/dk reverse")
        np.testing.assert_allclose(g_eps, fd_eps, rtol=GRAD_RTOL, err_msg="dL/deps reverse")
        np.testing.assert_allclose(g_C[0, 3], fd_C, rtol=GRAD_RTOL, err_msg="dL/dC reverse")

        (jvp_k, jvp_eps), _ = forward(jnp.stack([k, eps]), C, ref)
        np.testing.assert_allclose(jvp_k, fd_k, rtol=GRAD_RTOL, err_msg="dL/dk forward")
        np.testing.assert_allclose(jvp_eps, fd_eps, rtol=GRAD_RTOL, err_msg="dL/deps forward")

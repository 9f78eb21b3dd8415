"""The constraint-field law: identities that must hold exactly, and its singular points."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import controller
from absynth.sim.controller import field_torque, nonlinear_field_torque, projector

# float64 identities: relative error of the power identity.
POWER_RTOL = 1e-10


def _random_case(rng, n, l):
    C = rng.normal(size=(l, n))
    qdot = rng.normal(size=n) * rng.uniform(0.01, 3.0)
    k = rng.uniform(0.0, 5.0)
    eps = rng.uniform(0.0, 1.0)
    return C, qdot, k, eps


@pytest.fixture(autouse=True)
def strict_x64():
    # The controller is ours alone: hold it to float64 and no implicit rank promotion.
    with jax.enable_x64(True), jax.numpy_rank_promotion("raise"):
        yield


def test_projector_is_the_orthogonal_projector_onto_the_row_space():
    rng = np.random.default_rng(0)
    for n, l in [(2, 1), (4, 1), (4, 2), (4, 3), (7, 3)]:
        C = jnp.asarray(rng.normal(size=(l, n)))
        P = projector(C)
        np.testing.assert_allclose(P @ P, P, atol=1e-12)
        np.testing.assert_allclose(P, P.T, atol=1e-12)
        np.testing.assert_allclose(C @ (jnp.eye(n) - P), 0.0, atol=1e-12)
        assert np.isclose(np.trace(P), l)


def test_power_identity_holds_exactly_where_alpha_is_uncapped():
    rng = np.random.default_rng(1)
    checked = 0
    for n in range(2, 8):
        for l in range(1, n):
            for _ in range(20):
                C, qdot, k, eps = _random_case(rng, n, l)
                P = projector(jnp.asarray(C))
                a = float(qdot @ P @ qdot)
                b = float(qdot @ qdot) - a
                if a >= controller.ALPHA_MAX * b:
                    continue
                tau = field_torque(jnp.asarray(qdot), jnp.asarray(C), k, eps)
                power = float(controller.field_power(tau, qdot))
                expected = -(1.0 - eps) * k * a
                assert power == pytest.approx(expected, rel=POWER_RTOL, abs=1e-13), (n, l)
                assert power <= 1e-13
                checked += 1
    assert checked > 300  # most random draws are uncapped


@pytest.mark.quick
def test_power_where_the_cap_is_active_is_the_documented_one():
    # qdot almost in the row space of C: a / b far above alpha_max.
    C = jnp.array([[0.0, 1.0, 0.0, 3.0]])
    row = C[0] / jnp.linalg.norm(C[0])
    qdot = 2.0 * row + 1e-3 * jnp.array([1.0, 0.0, 0.0, 0.0])
    P = projector(C)
    a, k, eps, alpha_max = qdot @ P @ qdot, 1.3, 0.7, 10.0
    b = qdot @ qdot - a
    assert a > alpha_max * b
    tau, capped = controller.projected_field_torque(qdot, P, k, eps, alpha_max)
    assert bool(capped)
    np.testing.assert_allclose(tau @ qdot, -k * (a - eps * alpha_max * b), rtol=1e-12)


@pytest.mark.quick
def test_eps_one_is_power_neutral_and_eps_zero_purely_dissipative():
    rng = np.random.default_rng(2)
    C, qdot, k, _ = _random_case(rng, 4, 1)
    C, qdot = jnp.asarray(C), jnp.asarray(qdot)
    P = projector(C)
    np.testing.assert_allclose(field_torque(qdot, C, k, 0.0), -k * P @ qdot, rtol=1e-12)
    tau1 = field_torque(qdot, C, k, 1.0, alpha_max=1e9)
    assert abs(float(tau1 @ qdot)) < 1e-12 * float(jnp.abs(tau1).max() * jnp.abs(qdot).max())


@pytest.mark.quick
def test_zero_torque_when_the_constraint_is_satisfied():
    rng = np.random.default_rng(3)
    for n, l in [(4, 1), (4, 2), (6, 3)]:
        C = jnp.asarray(rng.normal(size=(l, n)))
        qdot = (jnp.eye(n) - projector(C)) @ jnp.asarray(rng.normal(size=n))
        np.testing.assert_allclose(C @ qdot, 0.0, atol=1e-12)
        for eps in (0.0, 0.5, 1.0):
            np.testing.assert_allclose(field_torque(qdot, C, 2.0, eps), 0.0, atol=1e-12)


@pytest.mark.quick
def test_seed_figure_2_example():
    # n = 2, l = 1, C = [-1 3], eps = 1: the field only redirects, it never dissipates.
    C = jnp.array([[-1.0, 3.0]])
    for angle in np.linspace(0.1, 3.0, 9):
        qdot = jnp.array([np.cos(angle), np.sin(angle)])
        tau = field_torque(qdot, C, 1.0, 1.0, alpha_max=1e9)
        assert abs(float(tau @ qdot)) < 1e-12


def test_nonlinear_law_with_a_linear_F_equals_the_linear_law():
    rng = np.random.default_rng(4)
    for n, l in [(2, 1), (4, 1), (4, 2), (5, 3)]:
        C, qdot, k, eps = _random_case(rng, n, l)
        C, qdot = jnp.asarray(C), jnp.asarray(qdot)
        np.testing.assert_allclose(
            nonlinear_field_torque(lambda v, C=C: C @ v, qdot, k, eps),
            field_torque(qdot, C, k, eps),
            rtol=1e-10,
            atol=1e-12,
        )


def test_nonlinear_law_power_identity():
    # A genuinely nonlinear coordination: qdot1^2 + qdot2 - 0.5 qdot4 = 0.
    def F(v):
        return jnp.array([v[0] ** 2 + v[1] - 0.5 * v[3]])

    rng = np.random.default_rng(5)
    for _ in range(30):
        qdot = jnp.asarray(rng.normal(size=4))
        k, eps = rng.uniform(0.1, 3.0), rng.uniform(0.0, 1.0)
        tau = nonlinear_field_torque(F, qdot, k, eps, alpha_max=1e9)
        J = jax.jacfwd(F)(qdot)
        a = qdot @ (J.T @ jnp.linalg.solve(J @ J.T, F(qdot)))
        np.testing.assert_allclose(tau @ qdot, -(1.0 - eps) * k * a, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("where", ["rest", "row_space", "near_row_space"])
def test_gradients_are_finite_at_the_singular_points(where):
    C0 = jnp.array([[0.0, 0.75, 0.0, 1.0]])
    row = C0[0] / jnp.linalg.norm(C0[0])
    qdot0 = {"rest": jnp.zeros(4), "row_space": 1.5 * row, "near_row_space": row + 1e-9}[where]

    def loss(qdot, C, k, eps):
        tau = field_torque(qdot, C, k, eps)
        return jnp.sum(tau**2) + controller.field_power(tau, qdot)

    value = jax.jit(loss)(qdot0, C0, 1.0, 0.8)
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(qdot0, C0, 1.0, 0.8)
    assert np.isfinite(value)
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))
    # Forward mode too.
    _, tangent = jax.jvp(lambda v: field_torque(v, C0, 1.0, 0.8), (qdot0,), (jnp.ones(4),))
    assert np.all(np.isfinite(np.asarray(tangent)))


def test_vmap_over_qdot_C_k_eps_equals_a_loop():
    rng = np.random.default_rng(6)
    cases = [_random_case(rng, 4, 2) for _ in range(5)]
    C = jnp.asarray(np.stack([c[0] for c in cases]))
    qdot = jnp.asarray(np.stack([c[1] for c in cases]))
    k = jnp.asarray([c[2] for c in cases])
    eps = jnp.asarray([c[3] for c in cases])
    batched = jax.jit(jax.vmap(field_torque))(qdot, C, k, eps)
    for i in range(len(cases)):
        np.testing.assert_allclose(
            batched[i], field_torque(qdot[i], C[i], k[i], eps[i]), rtol=1e-12, atol=1e-14
        )


@pytest.mark.quick
def test_bad_shapes_are_refused_with_the_shape_named():
    with pytest.raises(ValueError, match=r"\(l, n\) matrix with 1 <= l < n"):
        field_torque(jnp.ones(4), jnp.ones((4, 4)), 1.0, 0.0)
    with pytest.raises(ValueError, match="qdot must have shape"):
        field_torque(jnp.ones(3), jnp.ones((1, 4)), 1.0, 0.0)


def test_alpha_cap_and_double_where():
    a = jnp.array([0.0, 1.0, 5.0, 1.0, -0.5])
    b = jnp.array([0.0, 0.0, 1.0, 1.0, 2.0])
    alpha = controller.field_alpha(a, b, 3.0)
    np.testing.assert_allclose(alpha, [3.0, 3.0, 3.0, 1.0, -0.25])
    for i in range(5):
        g = jax.grad(lambda x: controller.field_alpha(x[0], x[1], 3.0))(jnp.array([a[i], b[i]]))
        assert np.all(np.isfinite(np.asarray(g)))


def test_the_viscous_law_with_k_times_the_projector_is_the_constraint_law_at_eps_zero():
    """Issue 55's identity: tau = -K qdot with K = k P_C is the constraint field at
    eps = 0, torque for torque (to float rounding), and its form is the projector."""
    rng = np.random.default_rng(5)
    C = jnp.asarray(rng.normal(size=(1, 4)))
    P = controller.projector(C)
    np.testing.assert_allclose(controller.viscous_form("constraint", C), P, atol=1e-6)
    for _ in range(20):
        qdot, k = jnp.asarray(rng.normal(size=4)), float(rng.uniform(0.1, 5.0))
        constraint, _ = controller.projected_field_torque(qdot, P, k, 0.0)
        viscous = controller.viscous_field_torque(qdot, k * P)
        np.testing.assert_allclose(viscous, constraint, rtol=1e-5, atol=1e-6)


def test_the_viscous_laws_power_is_its_symmetric_parts_and_a_curl_does_no_work():
    """Power identities: tau . qdot = -qdot^T K qdot for any K (only its symmetric part
    counts), and 0 (to rounding) for a curl between two joints."""
    rng = np.random.default_rng(6)
    for _ in range(20):
        qdot = jnp.asarray(rng.normal(size=4))
        K = jnp.asarray(rng.normal(size=(4, 4)))
        power = controller.field_power(controller.viscous_field_torque(qdot, K), qdot)
        sym = 0.5 * (K + K.T)
        np.testing.assert_allclose(power, -(qdot @ sym @ qdot), rtol=1e-5, atol=1e-6)
        curl = 3.0 * controller.viscous_form("curl q2-q4")
        work = controller.field_power(controller.viscous_field_torque(qdot, curl), qdot)
        assert abs(float(work)) <= 1e-6 * 3.0 * float(qdot @ qdot)  # 0 to rounding
    assert controller.parse_curl("curl q1-q3") == (0, 2)
    for bad in ("curl q2-q2", "curl q0-q1", "curl", "swirl q1-q2", "curl q1-qx"):
        with pytest.raises(ValueError, match="curl qI-qJ"):
            controller.viscous_form(bad)

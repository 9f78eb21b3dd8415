"""The reaching subject's plan, its pace, its impedance's geometry and the arm's redundancy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import reach_plan
from absynth.sim import subject as subj

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second

DT = 1e-3


def test_min_jerk_is_flash_and_hogans_profile(plan):
    D = np.linalg.norm(np.asarray(plan.aim - plan.start))
    T = float(plan.duration)
    ts = np.arange(0, 1.2, DT)
    x, v, a = jax.vmap(lambda t: reach_plan.min_jerk(plan, t))(jnp.asarray(ts))
    speed = np.linalg.norm(v, axis=1)
    # Straight path, rest to rest, peak speed 1.875 D / T at T / 2 (Flash & Hogan 1985).
    np.testing.assert_allclose(speed.max(), 1.875 * D / T, rtol=1e-4)
    assert abs(ts[np.argmax(speed)] - T / 2) <= DT
    np.testing.assert_allclose(x[0], plan.start, atol=1e-7)
    np.testing.assert_allclose(x[-1], plan.aim, atol=1e-7)
    assert speed[0] == 0 and speed[-1] == 0 and np.all(np.asarray(a[ts > T]) == 0)
    # Velocity and acceleration are the derivatives of the position.
    np.testing.assert_allclose(np.gradient(x, DT, axis=0)[5:-5], v[5:-5], atol=2e-3)
    np.testing.assert_allclose(np.gradient(v, DT, axis=0)[5:790], a[5:790], atol=2e-2)


def test_trial_to_trial_variability_is_drawn_from_the_seed():
    s = subj.healthy()
    start, target = jnp.zeros(3), jnp.array([0.1, 0.3, -0.2])
    one = reach_plan.draw_plan(s, start, target, jax.random.PRNGKey(3))
    again = reach_plan.draw_plan(s, start, target, jax.random.PRNGKey(3))
    other = reach_plan.draw_plan(s, start, target, jax.random.PRNGKey(4))
    assert float(one.duration) == float(again.duration)
    assert float(one.duration) != float(other.duration)
    durations = jnp.stack(
        [reach_plan.draw_plan(s, start, target, jax.random.PRNGKey(i)).duration for i in range(400)]
    )
    # Log-normal duration: the log's SD is duration_cv.
    np.testing.assert_allclose(np.std(np.log(durations)), s.duration_cv, rtol=0.15)


def test_the_null_direction_spans_the_jacobians_null_space():
    J = jax.random.normal(jax.random.PRNGKey(0), (3, 4))
    n = subj.null_direction(J)
    np.testing.assert_allclose(J @ n, 0.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(n), 1.0, rtol=1e-6)


def test_the_plan_realises_the_hand_motion_and_holds_the_synergy_up_to_its_regularisers():
    """``synergy_resolved`` at the seed's start posture and synergy: the hand error is
    J's damping, lambda^2 / (sigma^2 + lambda^2) of the hand motion at most, and what is
    left of the synergy the share rho^2 / (cn^2 + rho^2) of the pseudo-inverse's part.
    The damped least-squares solve of [J; c] it replaced fell short of the hand motion
    by up to 4 % here (lambda 0.02 against sigma_min([J; c]) 0.095)."""
    from absynth.study.analysis import reachability

    sp = subj.healthy()
    _, J = reachability.ArmKinematics(sp).kinematics(np.asarray(sp.start_posture, float))
    J = jnp.asarray(J, jnp.float32)
    c = jnp.asarray(sp.synergy / np.linalg.norm(sp.synergy), jnp.float32)
    n = subj.null_direction(J)
    task = jax.random.normal(jax.random.PRNGKey(1), (5, 3))
    x = np.asarray(jax.vmap(lambda h: subj.synergy_resolved(J, c, n, h))(task), float)
    Jn, cn, task = np.asarray(J, float), float(c @ n), np.asarray(task, float)
    lam, rho = subj.JACOBIAN_REGULARISATION, subj.SYNERGY_REGULARISATION
    sigma = np.linalg.svd(Jn, compute_uv=False)[-1]
    hand_err = np.linalg.norm(x @ Jn.T - task, axis=1) / np.linalg.norm(task, axis=1)
    assert np.all(hand_err <= lam**2 / (sigma**2 + lam**2) + 1e-5)
    pinv = task @ np.linalg.solve(Jn @ Jn.T + lam**2 * np.eye(3), Jn)
    left = np.abs(x @ np.asarray(c)) / np.abs(pinv @ np.asarray(c))
    np.testing.assert_allclose(left, rho**2 / (cn**2 + rho**2), rtol=1e-3, atol=1e-5)
    assert np.all(left < 0.02) and np.all(hand_err < 0.012)


def test_the_synergy_error_is_the_violation_of_the_coupling():
    s = subj.healthy()
    c = np.asarray(s.synergy) / np.linalg.norm(s.synergy)
    q = np.asarray(s.start_posture) + np.array([0.1, 0.4, 0.1, 0.2])
    qdot = np.array([0.0, 1.0, 0.5, -0.75])  # 0.75 * 1.0 - 0.75 = 0: the seed's coupling
    err, rate = subj.synergy_error(jnp.asarray(c), s.start_posture, jnp.asarray(q), qdot)
    np.testing.assert_allclose(err, c @ (q - np.asarray(s.start_posture)), rtol=1e-5)
    np.testing.assert_allclose(rate, 0.0, atol=1e-6)


def test_the_reference_at_the_intended_pace_is_the_time_indexed_min_jerk(plan):
    """Phase t / T at the rate 1 / T gives Flash & Hogan's reach; a slower rate the
    same path, slower: velocity in proportion, acceleration as its square."""
    T = float(plan.duration)
    for t in (0.1, 0.35, 0.6):
        x, v, a = reach_plan.min_jerk(plan, t)
        xr, vr, ar = reach_plan.reference(plan, t / T, 1.0 / T)
        np.testing.assert_allclose(np.stack([xr, vr, ar]), np.stack([x, v, a]), rtol=1e-5)
        xs, vs, as_ = reach_plan.reference(plan, t / T, 0.5 / T)
        np.testing.assert_allclose(xs, x, rtol=1e-6)
        np.testing.assert_allclose(vs, 0.5 * np.asarray(v), rtol=1e-5)
        np.testing.assert_allclose(as_, 0.25 * np.asarray(a), rtol=1e-5)


def test_the_speed_profile_is_the_min_jerk_speed_normalised(plan):
    T = float(plan.duration)
    D = np.linalg.norm(np.asarray(plan.aim - plan.start))
    for t in (0.05, 0.4, 0.7):
        _, v, _ = reach_plan.min_jerk(plan, t)
        speed = np.linalg.norm(v) / (1.875 * D / T)
        np.testing.assert_allclose(reach_plan.speed_profile(t / T), speed, rtol=1e-5)


def test_intrinsic_stiffness_is_the_literature_matrix_and_not_low_along_any_direction():
    """Tee et al.'s torque-independent K0 on shoulder flexion and the elbow, the planar
    shoulder value on the two other shoulder DOFs: symmetric, positive definite, its
    smallest stiffness along any unit joint direction 6.9 N m/rad (the redundant
    direction included: muscles do not know which direction the task ignores)."""
    K = np.asarray(subj.intrinsic_stiffness(subj.healthy()), float)
    np.testing.assert_allclose(K, K.T)
    np.testing.assert_allclose(K[2:, 2:], [[10.8, 2.67], [2.67, 8.67]])
    assert np.linalg.eigvalsh(K).min() > 6.5


def test_the_hand_ellipse_is_stiffest_along_the_shoulder_hand_line():
    shoulder, hand = jnp.zeros(3), jnp.array([0.3, 0.1, -0.2])
    S = np.asarray(subj.hand_shape(hand, shoulder, 2.5), float)
    u = np.asarray(hand) / np.linalg.norm(hand)
    w, V = np.linalg.eigh(S)
    np.testing.assert_allclose(w, [1.0, 1.0, 2.5], rtol=1e-6)
    np.testing.assert_allclose(abs(V[:, -1] @ u), 1.0, rtol=1e-6)

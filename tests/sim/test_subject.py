"""The reaching subject's plan and its view of the arm's redundancy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import subject as subj

DT = 1e-3


def _on_synergy(J, c, v):
    """The joint velocity that moves the hand at v with the synergy held (c . qdot = 0)."""
    return jnp.linalg.solve(jnp.concatenate([J, c[None]]), jnp.concatenate([v, jnp.zeros(1)]))


def _arm(sp, J, hand, qdot):
    """The arm at the start posture with a fixed Jacobian and test inertias, no bias."""
    return subj.ArmState(
        q=sp.start_posture.astype(jnp.float32),
        qdot=qdot,
        hand=hand,
        jacobian=J,
        inertia=jnp.eye(4) * 0.1,
        exo_inertia=jnp.eye(4) * 0.05,
        exo_residual=jnp.zeros(4),
        bias=jnp.zeros(4),
    )


@pytest.fixture(scope="module")
def plan():
    return subj.ReachPlan(
        start=jnp.array([0.0, 0.0, 0.0]), aim=jnp.array([0.1, 0.3, -0.2]), duration=jnp.array(0.8)
    )


def test_min_jerk_is_flash_and_hogans_profile(plan):
    D = np.linalg.norm(np.asarray(plan.aim - plan.start))
    T = float(plan.duration)
    ts = np.arange(0, 1.2, DT)
    x, v, a = jax.vmap(lambda t: subj.min_jerk(plan, t))(jnp.asarray(ts))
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
    one = subj.draw_plan(s, start, target, jax.random.PRNGKey(3))
    again = subj.draw_plan(s, start, target, jax.random.PRNGKey(3))
    other = subj.draw_plan(s, start, target, jax.random.PRNGKey(4))
    assert float(one.duration) == float(again.duration)
    assert float(one.duration) != float(other.duration)
    durations = jnp.stack(
        [subj.draw_plan(s, start, target, jax.random.PRNGKey(i)).duration for i in range(400)]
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
    from absynth.study import reachability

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
    err, rate = subj.synergy_error(s, jnp.asarray(q), jnp.asarray(qdot))
    np.testing.assert_allclose(err, c @ (q - np.asarray(s.start_posture)), rtol=1e-5)
    np.testing.assert_allclose(rate, 0.0, atol=1e-6)


def test_an_arm_on_its_plan_draws_no_reflex_whatever_the_delay(plan):
    """The reflexes compare the delayed state with the plan at that same moment.

    An arm that follows its plan exactly gets the same torque with a 50 ms reflex
    delay as with none; compared with the plan of now, the delayed state would read
    as a lag of v * delay (about 150 N/m * 35 mm at this plan's peak speed).
    """
    dt = 0.01
    J = jnp.asarray(np.random.default_rng(0).normal(0.0, 0.3, (3, 4)), jnp.float32)
    s = subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0)
    c = jnp.asarray(s.synergy / np.linalg.norm(s.synergy), jnp.float32)

    def torques(delay):
        sp = jax.tree_util.tree_map(jnp.asarray, s._replace(feedback_delay=delay))

        def step(state, k):
            t = k * dt
            x, v, _ = subj.min_jerk(plan, t)
            arm = _arm(sp, J, x, _on_synergy(J, c, v))
            tau, state, _ = subj.muscle_torque(
                sp, plan, state, arm, t, k, jax.random.PRNGKey(0), dt
            )
            return state, tau

        _, tau = jax.lax.scan(step, subj.initial_state(J, 8), jnp.arange(100))
        return np.asarray(tau)

    now, delayed = torques(0.0), torques(0.05)
    assert np.abs(now).max() > 0.1  # the feedforward of a real reach
    np.testing.assert_allclose(delayed, now, atol=1e-4)


def test_the_internal_model_carries_the_arms_own_viscosity_along_the_plan(plan):
    """A practised arm's feedforward includes its passive viscosity, along the plan.

    On its plan, the torque with joint damping D exceeds the torque without it by
    D qdot; off its plan (pushed along the redundant direction) the compensation is
    unchanged, so the arm's viscosity still resists the deviation. Without it, the
    viscosity's drag along every reach pushed the arm off its synergy; cancelled at
    the sensed velocity instead, undelayed, it was a positive velocity feedback.
    """
    t, dt, damping = 0.3, 1e-3, 0.4
    # A well-conditioned Jacobian (singular values 0.4 m/rad, |c . n| 0.98), so that
    # the plan's regularised solve is exact to ~0.3 %.
    Q, _ = np.linalg.qr(np.random.default_rng(2).normal(size=(4, 4)))
    J = jnp.asarray(0.4 * Q[:3], jnp.float32)
    s = subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0, feedback_delay=0.0)
    c = jnp.asarray(s.synergy / np.linalg.norm(s.synergy), jnp.float32)
    x, v, _ = subj.min_jerk(plan, t)
    on_plan = _on_synergy(J, c, v)

    def torque(joint_damping, qdot):
        sp = jax.tree_util.tree_map(jnp.asarray, s._replace(joint_damping=joint_damping))
        arm = _arm(sp, J, x, qdot)
        state = subj.initial_state(J, 2)._replace(jacobian_prev=J)
        key = jax.random.PRNGKey(0)
        tau, _, _ = subj.muscle_torque(sp, plan, state, arm, t, jnp.int32(0), key, dt)
        return np.asarray(tau)

    assert np.linalg.norm(on_plan) > 0.1  # mid-reach
    passive = torque(damping, on_plan) - torque(0.0, on_plan)
    np.testing.assert_allclose(passive, damping * np.asarray(on_plan), rtol=0.01, atol=1e-5)
    pushed = on_plan + 0.5 * subj.null_direction(J)
    np.testing.assert_allclose(
        torque(damping, pushed) - torque(0.0, pushed), passive, rtol=1e-4, atol=1e-6
    )


def test_the_null_impedance_moves_the_arm_along_its_redundant_direction_only(plan):
    """A synergy error draws a torque that accelerates the subject's model of its arm
    along n alone (J M^-1 tau = 0), with the same work along n as a torque along n.

    Pushed along n off its synergy, the arm's torque changes by the null impedance's
    alone (the hand is where the plan is, the Jacobian fixed). With the inertia of a
    real arm (not diagonal), a torque along n itself would accelerate the hand too.
    """
    t, dt = 0.3, 1e-3
    rng = np.random.default_rng(5)
    J = jnp.asarray(0.4 * np.linalg.qr(rng.normal(size=(4, 4)))[0][:3], jnp.float32)
    A = rng.normal(size=(4, 4))
    inertia = jnp.asarray(0.05 * (A @ A.T) + 0.02 * np.eye(4), jnp.float32)
    s = subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0, feedback_delay=0.0)
    sp = jax.tree_util.tree_map(jnp.asarray, s)
    c = jnp.asarray(s.synergy / np.linalg.norm(s.synergy), jnp.float32)
    x, v, _ = subj.min_jerk(plan, t)
    n = subj.null_direction(J)

    def torque(q):
        arm = _arm(sp, J, x, _on_synergy(J, c, v))._replace(
            q=q, inertia=inertia, exo_inertia=jnp.zeros((4, 4))
        )
        state = subj.initial_state(J, 2)._replace(jacobian_prev=J)
        key = jax.random.PRNGKey(0)
        return subj.muscle_torque(sp, plan, state, arm, t, jnp.int32(0), key, dt)[0]

    q0 = sp.start_posture.astype(jnp.float32)
    extra = np.asarray(torque(q0 + 0.2 * n) - torque(q0), float)
    accel = np.linalg.solve(np.asarray(inertia, float), extra)
    cn = float(c @ n)
    along = -float(s.synergy_stiffness) * cn * 0.2 * float(subj.synergy_gain(c, n))
    np.testing.assert_allclose(extra @ np.asarray(n), along, rtol=2e-3)
    assert abs(along) > 0.1  # a real restoring torque

    def hand_share(a):  # the hand's acceleration against the most J could give it [-]
        return np.linalg.norm(np.asarray(J) @ a) / (0.4 * np.linalg.norm(a))

    assert hand_share(accel) < 1e-3
    # A torque along n would move the hand by a good part of its acceleration here.
    assert hand_share(np.linalg.solve(np.asarray(inertia, float), along * np.asarray(n))) > 0.1


def test_in_the_hold_the_feedforward_does_not_feed_the_arms_own_motion_back(plan):
    """After the reach the plan asks for no motion, so the internal model's torque does
    not depend on how the arm moved over the last step: the J-dot qdot it corrects for
    is the plan's. With the sensed velocity there, a drift along n fed itself through
    an acceleration command ~ |qdot|^2 / (c . n) until a reach ran away."""
    t, dt = 1.2, 1e-3  # the plan's 0.8 s reach is over
    J = jnp.asarray(np.random.default_rng(0).normal(0.0, 0.3, (3, 4)), jnp.float32)
    s = subj.healthy()._replace(
        noise_sd=0.0, noise_floor=0.0, synergy_stiffness=0.0, synergy_damping=0.0
    )
    sp = jax.tree_util.tree_map(jnp.asarray, s)
    drift = 2.0 * subj.null_direction(J)  # moving along n: the hand stays put
    x, _, _ = subj.min_jerk(plan, t)
    arm = _arm(sp, J, x, drift)

    def torque(jacobian_prev):
        state = subj.initial_state(J, 2)._replace(jacobian_prev=jacobian_prev)
        key = jax.random.PRNGKey(0)
        return np.asarray(subj.muscle_torque(sp, plan, state, arm, t, jnp.int32(0), key, dt)[0])

    bent = J + dt * jnp.asarray(np.random.default_rng(1).normal(0.0, 1.0, (3, 4)), jnp.float32)
    np.testing.assert_allclose(torque(bent), torque(J), atol=1e-5)

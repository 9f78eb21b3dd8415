"""The two-rate learner against its closed form, in isolation and through the rollout."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import batch, learning, protocol, rollout, subject
from absynth.sim import plant as plant_lib

CFG = rollout.SimConfig(duration=1.2)
PROBE = 0.3  # [N m]: a small push along the arm's redundant direction
EXPOSURE, WASHOUT = 16, 8


def _subject(**over):
    return subject.healthy()._replace(movement_time=0.8, **over)


NOT_LEARNING = {"learning_rate_fast": 0.0, "learning_rate_slow": 0.0}


def _closed_form(f, n, s, z0=(0.0, 0.0)):
    """x(0..n-1) of the two-rate model for a constant f: z(n) = M^n (z0 - z*) + z*.

    With e = f - x the state z = (x_f, x_s) obeys z(n+1) = M z(n) + B f,
    M = diag(A) - B 1^T, so z* = (I - M)^-1 B f.
    """
    A = np.diag([s.retention_fast, s.retention_slow])
    B = np.array([s.learning_rate_fast, s.learning_rate_slow])
    M = A - np.outer(B, np.ones(2))
    z_star = np.linalg.solve(np.eye(2) - M, B * f)
    z = [np.linalg.matrix_power(M, i) @ (np.asarray(z0) - z_star) + z_star for i in range(n)]
    return np.array([zi.sum() for zi in z]), z[-1] if n else np.asarray(z0)


def test_the_update_is_the_two_rate_model_and_its_fixed_point_the_asymptote():
    s = subject.healthy()
    state, xs = learning.naive(), []
    for _ in range(400):
        xs.append(float(state.total))
        state = learning.update(state, 1.0 - state.total, s)
    expected, _ = _closed_form(1.0, 400, s)
    np.testing.assert_allclose(xs, expected, atol=2e-5)
    assert xs[-1] == pytest.approx(float(learning.asymptote(1.0, s)), abs=1e-3)
    assert float(learning.asymptote(1.0, s)) < 1.0  # retention < 1 leaves a residual error


@pytest.fixture(scope="module")
def run_trials(plant):
    sc = rollout.make_scenario(plant, subject=_subject())
    axes = batch.unbatched(sc)
    f = jax.jit(protocol.trials(plant, CFG, axes, lambda out: out.sums))

    def run(rows, subj=None):
        s = sc if subj is None else sc._replace(subject=batch.host_floats(subj))
        s = jax.tree_util.tree_map(jnp.asarray, batch.host_floats(s))
        _, outs = f(s, learning.naive((1,)), jnp.zeros(1, bool), batch.host_floats(rows))
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[0], outs)

    return sc, run


@pytest.fixture(scope="module")
def probed(run_trials):
    """EXPOSURE trials with the probe, then WASHOUT without; and the same trials (same
    seeds) with neither the probe nor learning: what the subject feels regardless."""
    _, run = run_trials
    exposure = protocol.block(EXPOSURE, probe=PROBE)
    washout = protocol.block(WASHOUT, seed_offsets=np.arange(WASHOUT) + EXPOSURE)
    rows = protocol.concat(exposure, washout)
    return run(rows), run(rows._replace(probe=0 * rows.probe), _subject(**NOT_LEARNING))


def test_with_learning_off_every_trial_is_the_reach_it_would_be_alone(plant, run_trials):
    sc, run = run_trials
    off = _subject(**NOT_LEARNING)
    outs = run(protocol.block(3, seed_offsets=[0, 5, 0]), off)
    np.testing.assert_array_equal(outs["learnt"], 0.0)
    single = jax.jit(lambda s: rollout.rollout(plant, CFG, s))
    for t, offset in enumerate([0, 5, 0]):
        alone = single(sc._replace(subject=off, seed=np.uint32(offset))).sums
        scale = np.abs(alone.qdot_outer).max()  # float32 sums in another compiled program
        np.testing.assert_allclose(
            outs["outcome"].qdot_outer[t], alone.qdot_outer, atol=1e-5 * scale
        )
    # Trials with the same seed are the same reach: nothing carried over.
    np.testing.assert_array_equal(outs["outcome"].qdot_outer[0], outs["outcome"].qdot_outer[2])


def test_a_constant_probe_is_learnt_at_the_two_rate_models_rates(probed):
    """x(n) follows the closed form for f = probe + what the reach feels without it."""
    s = _subject()
    # quiet: what the subject feels without the probe (its cuffs, the inertia it
    # mispredicts), trial by trial, with learning off and the same seeds.
    outs, quiet = probed
    felt_probe = outs["felt"][:EXPOSURE] - quiet["felt"][:EXPOSURE]
    # The probe is felt as itself (n . n phi = phi; projected onto phi): 2 % tolerance
    # for the feedback's own change of what the cuffs transmit as the reach changes.
    np.testing.assert_allclose(felt_probe, PROBE, rtol=0.02)
    bias = float(np.mean(quiet["felt"]))
    expected, _ = _closed_form(PROBE + bias, EXPOSURE, s)
    np.testing.assert_allclose(outs["learnt"][:EXPOSURE], expected, atol=0.03 * PROBE)
    # Wash-out: with the probe gone the learnt state decays as the model says, from
    # the state the last exposure trial left (z after EXPOSURE updates).
    _, z_next = _closed_form(PROBE + bias, EXPOSURE + 1, s)
    decay, _ = _closed_form(bias, WASHOUT, s, z0=z_next)
    np.testing.assert_allclose(outs["learnt"][EXPOSURE:], decay, atol=0.03 * PROBE)


def test_the_after_effect_opposes_the_first_exposure_and_decays(run_trials, probed):
    sc, _ = run_trials
    sums, quiet = (outs["outcome"] for outs in probed)
    c = np.asarray(sc.subject.synergy) / np.linalg.norm(sc.subject.synergy)
    # The net violation of the subject's synergy over the reach, c . (delta q) [rad],
    # against the same trial without probe or learning.
    drift = (sums.qdot_sum - quiet.qdot_sum) @ c * 1e-3
    first, late, after = drift[0], drift[EXPOSURE - 1], drift[EXPOSURE]
    assert abs(first) > 0.01  # the probe bends the coordination
    assert abs(late) < 0.6 * abs(first)  # learning undoes part of it
    assert np.sign(after) == -np.sign(first)  # the after-effect mirrors the first exposure
    assert abs(drift[-1]) < 0.5 * abs(after)  # and fades in the wash-out


def test_gradients_through_a_learning_block_equal_central_differences():
    """d/dk of what a three-trial block leaves learnt and of its last reach's effort,
    in float64 with the encoder quantum made negligible (as tune's gradient test)."""
    cfg = rollout.SimConfig(duration=0.3)
    with jax.enable_x64(True):
        plant = plant_lib.build_plant()
        sc = rollout.make_scenario(
            plant,
            subject=_subject(),
            k=1.0,
            C=[[0.0, 1.0, 0.0, 3.0]],
            plant_params=plant.defaults._replace(encoder_resolution=1e-12),
        )
        run = protocol.trials(plant, cfg, batch.unbatched(sc), lambda out: out.sums.effort)
        rows = jax.tree_util.tree_map(jnp.asarray, batch.host_floats(protocol.block(3)))
        state0 = learning.naive((1,), jnp.float64)

        def outputs(k):
            final, outs = run(
                sc._replace(field=sc.field._replace(k=k)), state0, jnp.zeros(1, bool), rows
            )
            return jnp.stack([final.total[0], outs["outcome"][0, -1]])

        k0, h = jnp.float64(1.0), 1e-5
        f = jax.jit(outputs)
        _, tangent = jax.jit(lambda k: jax.jvp(outputs, (k,), (jnp.ones_like(k),)))(k0)
        central = (f(k0 + h) - f(k0 - h)) / (2 * h)
    assert np.all(np.abs(np.asarray(central)) > 1e-6)  # both depend on k
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(central), rtol=2e-4)

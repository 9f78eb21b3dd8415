"""Closed-loop rollouts: vmap against a loop, determinism, and the physics they must show.

One compiled single-reach function and one compiled batch function serve every
test here (module-scoped), both recording traces; the default 2 s reach costs
milliseconds once compiled.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import metrics, rollout
from absynth.sim import subject as subj
from absynth.sim.types import ReachSums, SimConfig

MODIFIED_C = jnp.array([[0.0, 1.0, 0.0, 3.0]])  # the seed's non-natural coupling
# float32 rollouts, batched against unbatched: the same arithmetic, regrouped by XLA;
# 2000 closed-loop steps let the rounding differences grow to ~1e-4 relative. A
# batching bug (a leaf mapped to the wrong rollout) shows up as O(1).
VMAP_RTOL, VMAP_ATOL = 2e-3, 1e-5
# The field's summed squared step-to-step change weighs every encoder quantum the
# velocity estimate crosses: rounding that moves a crossing by a step changes it by a
# few % (0.7 and 2.2 % measured, vmap against a loop, of the six scenarios' worst two).
# Still far below a batching bug's O(1).
RTOL = {"field_jitter_sq": 5e-2}
ATOL = {}


@pytest.fixture(scope="module")
def cfg():
    return SimConfig(record=True)


@pytest.fixture(scope="module")
def run_one(plant, cfg):
    return jax.jit(lambda sc: rollout.rollout(plant, cfg, sc))


@pytest.fixture(scope="module")
def run_batch(plant, cfg):
    return jax.jit(jax.vmap(lambda sc: rollout.rollout(plant, cfg, sc)))


def _stack(scenarios):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scenarios)


@pytest.fixture(scope="module")
def scenarios(plant):
    small = subj.healthy()._replace(height=1.60, mass=55.0, female=1.0)
    misaligned = plant.defaults._replace(misalignment=np.array([0.01, -0.01, 0.015]))
    return [
        rollout.make_scenario(plant, k=0.0, C=MODIFIED_C),
        rollout.make_scenario(plant, k=1.0, eps=0.0, C=MODIFIED_C),
        rollout.make_scenario(plant, k=1.0, eps=1.0, C=MODIFIED_C),
        rollout.make_scenario(plant, k=1.0, eps=0.0, C=MODIFIED_C, seed=7),
        rollout.make_scenario(
            plant,
            k=0.4,
            eps=0.8,
            C=MODIFIED_C,
            subject=small,
            plant_params=misaligned,
            target=[0.15, 0.25, -0.15],
            seed=3,
        ),
        rollout.make_scenario(plant, k=3.0, eps=0.0, C=MODIFIED_C),
    ]


@pytest.fixture(scope="module")
def batch(run_batch, scenarios):
    return jax.block_until_ready(run_batch(_stack(scenarios)))


def _metrics(plant, cfg, out, ref):
    return {k: float(v) for k, v in metrics.reach_metrics(out, ref.hand, cfg, plant.dt).items()}


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_vmap_equals_a_python_loop(run_one, scenarios, batch):
    for i, sc in enumerate(scenarios):
        single = run_one(sc)
        for name, a, b in zip(ReachSums._fields, single.sums, _take(batch.sums, i)):
            rtol, atol = RTOL.get(name, VMAP_RTOL), ATOL.get(name, VMAP_ATOL)
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=f"scenario {i}: {name}")
        np.testing.assert_allclose(single.hand, batch.hand[i], rtol=VMAP_RTOL, atol=VMAP_ATOL)


def test_the_viscous_law_at_k_p_c_runs_the_constraint_laws_reach(plant, run_one, scenarios):
    """Issue 55: the viscous law with K = k P_C reproduces the constraint law at eps = 0
    step for step (the same compiled program; only the torque's rounding differs)."""
    from absynth.sim import controller

    constraint = run_one(scenarios[1])  # k = 1, eps = 0, C = MODIFIED_C
    K = controller.projector(MODIFIED_C)
    viscous = run_one(rollout.make_scenario(plant, k=0.0, C=MODIFIED_C, K=K))
    for name, a, b in zip(ReachSums._fields, constraint.sums, viscous.sums):
        rtol, atol = RTOL.get(name, VMAP_RTOL), ATOL.get(name, VMAP_ATOL)
        np.testing.assert_allclose(b, a, rtol=rtol, atol=atol, err_msg=name)
    np.testing.assert_allclose(viscous.hand, constraint.hand, rtol=VMAP_RTOL, atol=VMAP_ATOL)


def test_same_seed_same_result_other_seed_other_result(run_one, scenarios):
    a, b = run_one(scenarios[1]), run_one(scenarios[1])
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    other = run_one(scenarios[3])  # same gains, seed 7
    assert float(jnp.max(jnp.abs(other.hand - a.hand))) > 1e-4


def test_unrolling_the_inner_scan_changes_nothing_but_speed(plant, cfg, run_one, scenarios):
    unrolled = dataclasses.replace(cfg, unroll=3)  # 3 does not divide 10
    one = run_one(scenarios[4])
    three = jax.jit(lambda sc: rollout.rollout(plant, unrolled, sc))(scenarios[4])
    for name, a, b in zip(ReachSums._fields, one.sums, three.sums):
        rtol, atol = RTOL.get(name, VMAP_RTOL), ATOL.get(name, VMAP_ATOL)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=name)
    np.testing.assert_allclose(one.hand, three.hand, rtol=VMAP_RTOL, atol=VMAP_ATOL)
    assert float(jnp.max(jnp.abs(one.hand[-1] - one.hand[0]))) > 1e-2  # it moved


def test_changing_any_swept_value_does_not_recompile(run_one, scenarios, plant):
    run_one(scenarios[0])
    compiled = run_one._cache_size()
    for sc in scenarios[1:]:
        run_one(sc)
    heavy = rollout.make_scenario(
        plant,
        k=2.0,
        subject=subj.patient(),
        seed=11,
        plant_params=plant.defaults._replace(cuff_stiffness=5000.0),
    )
    run_one(heavy)
    assert run_one._cache_size() == compiled


def test_transparent_mode_has_exactly_zero_controller_power(batch):
    assert float(batch.sums.energy[0]) == 0.0
    assert float(batch.sums.energy_measured[0]) == 0.0


def test_eps_one_dissipates_far_less_than_eps_zero(plant, cfg, batch):
    ref = _take(batch, 0)
    dissipative = _metrics(plant, cfg, _take(batch, 1), ref)
    neutral = _metrics(plant, cfg, _take(batch, 2), ref)
    assert dissipative["mean_power"] < -0.02  # the field works
    # On the controller's own estimate the law is power-neutral but for capped steps;
    # on the true velocity the estimate's lag leaves a little.
    assert abs(neutral["mean_power_measured"]) < 0.05 * abs(dissipative["mean_power_measured"])
    assert abs(neutral["mean_power"]) < 0.2 * abs(dissipative["mean_power"])


def test_transparent_subject_reaches_the_target(plant, cfg, batch):
    ref = _take(batch, 0)
    m = _metrics(plant, cfg, ref, ref)
    assert m["endpoint_error"] < 0.02
    assert m["hand_path_dev_rms"] == 0.0
    assert 0.3 < m["peak_hand_speed"] < 1.5
    assert not m["diverged"]


def test_natural_transparent_coupling_is_the_seeds(plant, cfg, run_one):
    out = run_one(rollout.make_scenario(plant))
    m = _metrics(plant, cfg, out, out)
    # Seed: regression of qdot4 on qdot2 gave C = [0 0.75 0 1], i.e. slope -0.75.
    assert -0.9 < m["coupling_slope"] < -0.6
    assert m["coupling_r2"] > 0.8


def test_imposing_the_seeds_C_lowers_the_residual_and_leaves_the_hand(plant, cfg, batch):
    ref = _take(batch, 0)
    free = _metrics(plant, cfg, ref, ref)
    imposed = _metrics(plant, cfg, _take(batch, 1), ref)
    stronger = _metrics(plant, cfg, _take(batch, 5), ref)
    # The field acts on the null space only through C's projection on it, against the
    # subject's own feedforward: k = 1 moves the coordination, k = 3 moves it further.
    assert imposed["constraint_residual"] < free["constraint_residual"] - 0.015
    assert stronger["constraint_residual"] < imposed["constraint_residual"] - 0.015
    assert imposed["hand_path_dev_rms"] < 0.02  # "not significantly modified"
    assert imposed["cuff_force_wrist"] > free["cuff_force_wrist"]  # the exo pushes harder


def test_batched_subject_and_misalignment_rollout_is_sane(plant, cfg, batch):
    out = _take(batch, 4)
    m = _metrics(plant, cfg, out, out)
    assert not m["diverged"]
    assert m["endpoint_error"] < 0.03
    # The smaller subject's start point is closer to its shoulder than the nominal one's.
    assert float(jnp.linalg.norm(out.start)) < float(jnp.linalg.norm(batch.start[0]))


def test_recorded_traces_agree_with_the_sums(run_one, scenarios):
    out = run_one(scenarios[1])
    tr = out.trace
    assert tr.q.shape == (200, 4) and out.hand.shape == (200, 3)
    np.testing.assert_allclose(tr.power, jnp.sum(tr.tau_c * tr.qdot, axis=1), rtol=1e-5, atol=1e-7)
    # The exo and the arm move together through the cuffs (in the first 0.5 s within
    # 0.02 rad; at the end of the movement the field's torque bends the cuffs ~0.024).
    np.testing.assert_allclose(tr.q[:50], tr.arm_q[:50], atol=0.02)
    np.testing.assert_allclose(tr.q, tr.arm_q, atol=0.05)
    assert float(jnp.abs(tr.cuff_force_wrist).max()) > 0.0


def test_a_field_against_the_reach_itself_lengthens_it(plant, cfg, run_one):
    """The movement time is the interaction's: a field whose C is the reach's own
    direction in joint space (C = v^T J at the start posture) resists the hand's
    motion, the reference's phase waits for a hand that lags (motor.phase_rate), and
    the reach takes longer; a reference indexed by time alone barely would."""
    from absynth.study.analysis import reachability

    sp = subj.healthy()
    _, J = reachability.ArmKinematics(sp).kinematics(np.asarray(sp.start_posture, float))
    v = np.asarray(subj.PAPER_TARGET) / np.linalg.norm(subj.PAPER_TARGET)
    along = (v @ J)[None]
    free = run_one(rollout.make_scenario(plant, C=along))
    held = run_one(rollout.make_scenario(plant, k=3.0, C=along))
    timed = run_one(  # phase stopping off: a reference that never waits
        rollout.make_scenario(plant, k=3.0, C=along, subject=sp._replace(phase_lag_tolerance=1.0))
    )
    t_free, t_held, t_timed = (
        _metrics(plant, cfg, o, free)["movement_time"] for o in (free, held, timed)
    )
    assert t_held > 1.1 * t_free, (t_free, t_held)
    assert t_held - t_free > 2 * (t_timed - t_free), (t_free, t_held, t_timed)


@pytest.mark.quick
def test_the_carry_is_the_lanes_own_from_the_start_and_unchanged():
    """``rollout._per_lane``: under vmap every leaf gets the lane axis (so the scans'
    bodies are batched once); its value and derivative are the tree's own, batched or not."""
    x, flag = jnp.array([1.0, -0.0, 2.0]), jnp.array(True)
    w = jnp.arange(5.0)

    def lanes(w):
        own = rollout._per_lane({"x": x, "flag": flag}, w)
        return own["x"] * w, own["flag"]

    vx, vflag = jax.vmap(lanes)(w)
    assert vx.shape == (5, 3) and vflag.shape == (5,)
    np.testing.assert_array_equal(np.signbit(vx[1]), np.signbit(x))  # -0.0 kept
    grad = jax.grad(lambda s: jax.vmap(lambda w: rollout._per_lane(s * x, w).sum())(w).sum())
    assert float(grad(2.0)) == pytest.approx(5 * float(x.sum()))
    assert float(jax.grad(lambda s: rollout._per_lane(s * x, w).sum())(2.0)) == float(x.sum())
    # a leaf that is batched already keeps its lanes
    np.testing.assert_array_equal(jax.vmap(lambda w: rollout._per_lane(w, 0.0))(w), w)

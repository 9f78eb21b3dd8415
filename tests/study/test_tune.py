"""Tuning through the simulation: the gradient, the optimiser, and a small problem solved."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import trees
from absynth.study.commands import optim, tune, tune_problem
from absynth.study.config import sweep_file

TINY = """
[run]
name = "tiny_tune"
seed = 4
repetitions = 2

[sim]
duration = 0.6
reach_margin = 0.1

[controller]
k = 0.05
eps = 0.1
C = [[0, 1, 0, 3]]

[subject]
movement_time = 0.4

[targets]
points = [[0.06, 0.15, -0.10]]

[tune]
free = ["controller.k", "controller.eps"]
bounds = { "controller.k" = [0.0, 1.5] }
steps = 60   # at k's bound the loss falls by 0.2 % from eps 0 to 1: Adam climbs it from step ~20
learning_rate = 0.2
schedule = "constant"

[tune.loss]
hand_path = 1e5
energy = 1.0
constraint = 2000.0
residual_target = 0.05

[tune.holdout]
repetitions = 2    # the training batch's shape: no further compilation
seed = 9
"""


def no_check(subject, offsets):
    return [""] * len(offsets)


# --- the optimiser ----------------------------------------------------------


@pytest.mark.quick
def test_adam_matches_its_definition_and_respects_bounds():
    params = {"a": jnp.array(1.0), "b": jnp.array([0.5, -0.5])}
    grads = {"a": jnp.array(0.3), "b": jnp.array([-2.0, 4.0])}
    lo = {"a": jnp.array(0.0), "b": jnp.array([-1.0, -0.6])}
    hi = {"a": jnp.array(2.0), "b": jnp.array([0.6, 1.0])}
    state = optim.adam_init(params)
    new, state = optim.adam_update(grads, state, params, 0.1, lo, hi)
    # First bias-corrected Adam step: -lr * g / (|g| + eps) = -lr * sign(g).
    np.testing.assert_allclose(new["a"], 0.9, rtol=1e-5)
    np.testing.assert_allclose(new["b"], [0.6, -0.6], rtol=1e-5)  # both at their bounds
    assert int(state.count) == 1
    for _ in range(50):
        new, state = optim.adam_update(grads, state, new, 0.5, lo, hi)
        for k in new:
            assert np.all(new[k] >= lo[k]) and np.all(new[k] <= hi[k])


@pytest.mark.quick
def test_a_config_with_nothing_free_is_refused_before_any_file(tmp_path):
    from absynth.study.config.schema import ConfigError

    bare = TINY.split("[tune]")[0]
    with pytest.raises(ConfigError, match="no \\[tune\\] section"):
        tune.run(sweep_file.loads(bare), tmp_path / "run", check=no_check)
    assert not (tmp_path / "run").exists()


@pytest.mark.quick
def test_schedules():
    cos = optim.schedule("cosine", 1.0, 10, decay=0.1)
    assert cos(0) == pytest.approx(1.0) and cos(10) == pytest.approx(0.1)
    assert optim.schedule("constant", 0.3, 10)(7) == 0.3
    with pytest.raises(ValueError, match="unknown schedule"):
        optim.schedule("linear", 1.0, 10)


# --- the gradient -----------------------------------------------------------
#
# Autodiff through the closed-loop rollout and the tuning loss against central
# finite differences, in float64 (the encoder quantum made negligible: a
# quantiser is piecewise constant, and straight-through gradients are exact only
# for the unquantised signal). Reverse mode runs as tune takes it (through
# rematerialised samples), forward mode as one jacfwd; both against the same
# differences, for two weightings of the loss that one compiled program serves
# (the weights are its arguments).

GRAD = TINY.replace("duration = 0.6", "duration = 0.2").replace(
    "reach_margin = 0.1", "reach_margin = 0.0"
)
CHECKS = [("k", ()), ("eps", ()), ("C", (0, 3)), ("C", (0, 1))]
WEIGHTINGS = {
    # the hand path and the field's energy alone: each visible in the gradient
    "hand_and_energy": {
        "hand_path": 1e4,
        "energy": 50.0,
        "constraint": 0.0,
        "residual_target": 0.0,
        "coordination": 0.0,
    },
    # the config's: the coordination term on top
    "with_coordination": None,
}
FD_STEP, GRAD_RTOL = 1e-5, 2e-4


@pytest.fixture(scope="module")
def gradient_problem():
    """One float64 problem (k, eps and C free) and its central differences, shared
    by every gradient check: one batch, one set of references, and three compiled
    programs (references, reverse mode, forward mode)."""
    overrides = [
        'tune.free=["controller.k", "controller.eps", "controller.C"]',
        "tune.loss.coordination=20.0",
        "tune.loss.constraint=0.0",
        "controller.k=0.8",
        "controller.eps=0.5",
        "plant.encoder_resolution=1e-12",
    ]
    with jax.enable_x64(True):
        problem = tune_problem.Problem(sweep_file.loads(GRAD, overrides), check=no_check)
        sc, axes = problem.batch()
        refs = problem.references(sc, axes)
        theta = {n: jnp.asarray(v) for n, v in problem.theta0.items()}
        weights = {
            name: problem.loss_weights()
            if w is None
            else trees.host_floats({k: np.asarray(v, float) for k, v in w.items()})
            for name, w in WEIGHTINGS.items()
        }
        problem.mode = "reverse"  # its loss value serves the differences: no third program
        fd = {}
        for wname, w in weights.items():
            for name, idx in CHECKS:
                plus, minus = dict(theta), dict(theta)
                plus[name] = theta[name].at[idx].add(FD_STEP)
                minus[name] = theta[name].at[idx].add(-FD_STEP)
                fd[wname, name, idx] = (
                    problem.value_and_grad(plus, sc, axes, refs, w)[0]
                    - problem.value_and_grad(minus, sc, axes, refs, w)[0]
                ) / (2 * FD_STEP)
    # Returned outside the context: a yield inside it left float64 on for the rest of
    # the module, so the small problem below ran in float64 (other noise draws, other
    # losses) under xdist and in float32 alone.
    return problem, (theta, sc, axes, refs), weights, fd


@pytest.mark.slow
@pytest.mark.parametrize("weighting", list(WEIGHTINGS))
@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_gradients_through_the_rollout_equal_central_differences(gradient_problem, mode, weighting):
    problem, args, weights, fd = gradient_problem
    with jax.enable_x64(True):
        problem.mode = mode  # the same problem, differentiated the other way
        total, terms, grad = problem.value_and_grad(*args, weights[weighting])
        assert np.isfinite(float(total)) and float(total) > 0
        assert float(terms["hand_path"]) > 0 and float(terms["energy"]) > 0  # it dissipates
        assert (float(terms["coordination"]) > 0) == (weighting == "with_coordination")
        for name, idx in CHECKS:
            np.testing.assert_allclose(
                grad[name][idx],
                fd[weighting, name, idx],
                rtol=GRAD_RTOL,
                atol=1e-8,
                err_msg=f"{mode}, {weighting}: dL/d{name}{idx}",
            )


# --- a small problem, solved ------------------------------------------------


AGAIN_STEPS = 5  # the second run: its first steps must be the first run's, to the digit


@pytest.fixture(scope="module")
def tuned_twice(tmp_path_factory):
    """The small problem tuned, and tuned again for its first few steps (a constant
    schedule: the same steps, the same compiled programs)."""
    spec = sweep_file.loads(TINY)
    runs = []
    for i, again in enumerate((spec, sweep_file.loads(TINY, [f"tune.steps={AGAIN_STEPS}"]))):
        out = tmp_path_factory.mktemp(f"tune{i}")
        tune.run(again, out / "run", check=no_check)
        runs.append(out / "run")
    return spec, runs


def _log(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_tuning_from_a_poor_start_beats_the_best_grid_point(tuned_twice):
    spec, (run, _) = tuned_twice
    problem = tune_problem.Problem(spec, check=no_check)
    sc, axes = problem.batch()
    refs = problem.references(sc, axes)
    grid = [(k, e) for k in np.linspace(0.0, 1.5, 7) for e in np.linspace(0.0, 1.0, 5)]
    losses = [
        float(problem.evaluate({"k": jnp.float32(k), "eps": jnp.float32(e)}, sc, axes, refs)[0])
        for k, e in grid
    ]
    start = float(
        problem.evaluate(
            {n: jnp.asarray(v, jnp.float32) for n, v in problem.theta0.items()}, sc, axes, refs
        )[0]
    )
    import json

    final = json.loads((run / "manifest.json").read_text())["final_loss"]
    assert final < start
    assert final <= min(losses) * (1 + 1e-3), (final, min(losses), grid[int(np.argmin(losses))])


@pytest.mark.slow
def test_bounds_hold_and_the_same_config_gives_the_same_trajectory(tuned_twice):
    spec, (a, b) = tuned_twice
    log_a, log_b = _log(a / "tune_log.csv"), _log(b / "tune_log.csv")
    assert len(log_a) == spec.tune["steps"] and len(log_b) == AGAIN_STEPS
    expected = {
        "step",
        "loss",
        "hand_path",
        "energy",
        "constraint",
        "coordination",
        "controller.k",
        "controller.eps",
        "grad_norm",
        "time_s",
    }
    assert expected <= set(log_a[0])
    for ra in log_a:
        assert 0.0 <= float(ra["controller.k"]) <= 1.5
        assert 0.0 <= float(ra["controller.eps"]) <= 1.0
    for ra, rb in zip(log_a[:AGAIN_STEPS], log_b, strict=True):
        for key in ra:
            if key != "time_s":
                assert ra[key] == rb[key], key
    tuned = sweep_file.read_with_includes(a / "tuned.toml")
    assert set(tuned["controller"]) == {"k", "eps"}
    assert (a / "holdout.json").is_file()


def test_the_summary_says_flagged_reaches_first():
    """Issue 54: unstable and unfinished reaches in the loss are the headline."""
    from absynth.study.commands import tune

    row = {"loss": 1.0, "time_s": 0.1, "diverged": 0, "unstable": 2, "unfinished": 1}
    held = {"reaches": 0}
    lines = tune.summary([row, row], held, "run").strip().splitlines()
    assert lines[0].startswith("flagged reaches at the last step: 2 unstable, 1 unfinished")
    quiet = row | {"unstable": 0, "unfinished": 0}
    assert tune.summary([quiet, quiet], held, "r").strip().startswith("loss")

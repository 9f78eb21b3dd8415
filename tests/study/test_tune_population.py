"""``absynth tune`` over a population: the risk measure, and held-out subjects."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from absynth.study.commands import tune, tune_problem
from absynth.study.config import sweep_file
from absynth.study.config.schema import ConfigError

POPULATION = """\
[subject.population]   # anthropometry and the null feedback only
n = 4
seed = 3
preset = "patient"
behaviour = false
vary = { synergy_stiffness = [3.0, 12.0] }
"""
TOY = """
[run]
name = "toy"
repetitions = 1
[sim]
duration = 0.3
[controller]
k = 0.1
eps = 0.0
C = [[0, 1, 0, 3]]
{population}[targets]
points = [[0.10, 0.30, -0.20]]
[tune]
free = ["controller.k"]
steps = 6
learning_rate = 0.3
schedule = "constant"
risk = "cvar"
cvar_alpha = 0.5
[tune.loss]
constraint = 2000.0
residual_target = 0.1
[tune.holdout]
repetitions = 1
seed = 4
""".replace("{population}", POPULATION)


@pytest.mark.quick
def test_cvar_is_the_mean_of_the_worst_share():
    losses = jnp.asarray([1.0, 5.0, 3.0, 2.0])
    assert float(tune_problem.cvar(losses, 0.25)) == 5.0
    assert float(tune_problem.cvar(losses, 0.5)) == 4.0
    assert float(tune_problem.cvar(losses, 1.0)) == pytest.approx(2.75)


@pytest.mark.quick
def test_a_risk_over_subjects_needs_a_population():
    with pytest.raises(ConfigError, match="needs a subject.population"):
        tune_problem.Problem(sweep_file.loads(TOY.replace(POPULATION, "")))


@pytest.mark.slow
def test_population_tuning_lowers_the_held_out_risk(tmp_path):
    spec = sweep_file.loads(TOY)
    run_dir = tune.run(spec, tmp_path / "tune")
    holdout = json.loads((run_dir / "holdout.json").read_text())
    assert holdout["subjects"] == 4 and holdout["subjects_seed"] == 4
    start, tuned = holdout["start"], holdout["tuned"]
    assert len(start["per_subject_loss"]) == 4
    problem = tune_problem.Problem(spec)
    assert tuned["params"]["controller.k"] > 0.1  # the constraint asks for more field
    assert tuned["cvar_0.5"] < start["cvar_0.5"]
    assert tuned["cvar_0.5"] >= tuned["subject_mean_loss"] - 1e-9  # the tail is the worse half
    # The training loss is the CVaR of the per-subject losses it logs.
    sc, axes = problem.batch()
    refs = problem.references(sc, axes, problem.groups(problem.plan))
    theta = {"k": jnp.asarray(0.1, jnp.float32)}
    total, terms = problem.evaluate(theta, sc, axes, refs)
    per = np.sort(np.asarray(terms["per_subject"]))[::-1]
    assert float(total) == pytest.approx(per[:2].mean(), rel=1e-6)

"""Plausible models (``--models N``): the draws, the lanes they make, and the robustness
of a verdict over them."""

import re

import numpy as np
import pytest
from conftest import run_cli

from absynth.sim import plant, subject
from absynth.study.analysis import robustness
from absynth.study.config import models, population
from absynth.study.config.schema import ConfigError


def _draw(n=64, seed=0, **extra):
    return models.draw(models.parse({"n": n, "seed": seed, **extra}))


@pytest.mark.quick
def test_model_0_is_the_defaults_and_the_draws_fill_every_range_evenly():
    table, X, values = _draw(64)
    assert X.shape == (65, len(subject.SUBJECT_ASSUMPTIONS) + len(plant.PLANT_ASSUMPTIONS))
    healthy, defaults = subject.healthy(), plant.build_plant().defaults
    for j, f in enumerate(table):
        section, name = f["key"].split(".")
        own = np.asarray(getattr(healthy if section == "subject" else defaults, name), float)
        np.testing.assert_allclose(values[f["key"]][0], own, err_msg=f["key"])
        drawn = X[1:, j]
        assert np.all((f["low"] <= drawn) & (drawn <= f["high"])), f["key"]
        # Low discrepancy: each eighth of the range holds 8 of the 64 draws, give or take
        # one (64 independent uniform draws would leave some eighth with 3 or 13).
        counts = np.histogram(drawn, bins=8, range=(f["low"], f["high"]))[0]
        assert counts.min() >= 7 and counts.max() <= 9, (f["key"], counts)
    # A factor multiplies the default; a synergy keeps its last joint's coefficient.
    j = [f["key"] for f in table].index("subject.synergy")
    syn = values["subject.synergy"]
    np.testing.assert_allclose(syn[:, 3], 1.0)
    np.testing.assert_allclose(syn[:, 1], 0.75 * X[:, j])
    # Reproducible by seed; another seed is another design.
    assert np.array_equal(_draw(64)[1], X)
    assert not np.allclose(_draw(64, seed=1)[1][1:], X[1:])


@pytest.mark.quick
def test_a_bad_range_or_count_is_refused_naming_it():
    cases = {
        "subject.feedback_delay: plausible range [0.08, 0.03]": {
            "ranges": {"subject.feedback_delay": [0.08, 0.03]}
        },
        "LOW,HIGH, two numbers": {"ranges": {"subject.feedback_delay": [float("nan"), 0.1]}},
        "outside what the parameter allows": {"ranges": {"subject.noise_sd": [-1.0, 0.1]}},
        "did you mean subject.feedback_delay": {"ranges": {"subject.feedbak_delay": [0, 1]}},
        "needs at least 38 models": {"design": "saltelli"},
        "one of sobol, saltelli": {"design": "latin"},
    }
    for message, extra in cases.items():
        with pytest.raises(ConfigError, match=re.escape(message)):
            models.parse({"n": 8, **extra})
    with pytest.raises(ConfigError, match=r"--models 1: the number of plausible models"):
        models.parse({"n": 1})
    # A range given is the one drawn from.
    table, X, _ = _draw(16, ranges={"subject.use_dependent_rate": [0.01, 0.02]})
    j = [f["key"] for f in table].index("subject.use_dependent_rate")
    assert X[1:, j].min() >= 0.01 and X[1:, j].max() <= 0.02
    assert table[j]["provenance"] == "given: --models-range"


@pytest.mark.quick
def test_every_model_runs_the_same_subjects_model_major():
    pop = population.parse(
        {"n": 2, "seed": 3, "models": {"n": 3}, "vary": {"feedback_delay": [0.03, 0.06]}}, {}
    )
    lanes = population.sample(pop)
    assert len(lanes["subject.height"]) == 8  # (1 + 3 models) x 2 subjects
    h = np.reshape(lanes["subject.height"], (4, 2))
    assert np.all(h == h[:1]) and h[0, 0] != h[0, 1]  # the same two people in every model
    # The population varies the delay, so the models do not draw it.
    delay = np.reshape(lanes["subject.feedback_delay"], (4, 2))
    assert np.all(delay == delay[:1]) and delay[0, 0] != delay[0, 1]
    assert "subject.feedback_delay" not in {f["key"] for f in population.model_draws(pop)[0]}
    # One subject per model: the preset's person, the model's values alone.
    one = population.sample(population.parse({"n": 1, "models": {"n": 3}}, {}))
    assert one["subject.height"] == [1.75] * 4 and one["subject.sex"] == ["male"] * 4
    assert len(set(one["subject.use_dependent_rate"])) == 4
    assert one["subject.use_dependent_rate"][0] == float(subject.healthy().use_dependent_rate)
    assert len({tuple(v) for v in one["plant.exo_damping"]}) == 4


@pytest.mark.quick
def test_a_split_finds_the_value_where_a_verdict_flips():
    x = np.linspace(0, 1, 41)
    s = robustness.split(x, x > 0.3)
    assert s["above"] and s["agreement"] == 1.0 and abs(s["at"] - 0.3) < 0.03
    s = robustness.split(x, x < 0.6)
    assert not s["above"] and abs(s["at"] - 0.6) < 0.03
    # Nothing to split: no value, the majority's share.
    s = robustness.split(x, np.ones_like(x, bool))
    assert not np.isfinite(s["at"]) and s["agreement"] == 1.0


@pytest.mark.quick
def test_the_indices_name_the_assumption_an_effect_depends_on():
    table, X, _ = _draw(64)
    j = [f["key"] for f in table].index("subject.use_dependent_rate")
    y = np.sin(40 * X[1:, j]) + X[1:, j] * 5
    prob = robustness.problem(table)
    si = robustness.indices(prob, X[1:], y, "sobol", seed=0)
    assert int(np.nanargmax(si["S1"])) == j and si["S1"][j] > 0.5
    assert np.all(np.isnan(si["ST"]))  # the Sobol' sequence gives no total indices
    # Saltelli's scheme: first-order and total; a product's factors interact.
    table, X, _ = models.draw(models.parse({"n": 76, "design": "saltelli"}))
    a = [f["key"] for f in table].index("subject.hand_stiffness")
    u = (X[1:, a] - 100) / 200
    v = (X[1:, j] - 0.005) / 0.095
    si = robustness.indices(robustness.problem(table), X[1:], u * v, "saltelli", seed=0)
    top = set(np.argsort(-si["ST"])[:2])
    assert top == {a, j} and si["ST"][a] > si["S1"][a]
    # Too few draws for RBD-FAST: NaN, not a number that means nothing.
    assert np.all(np.isnan(robustness.indices(prob, X[1:9], y[:8], "sobol", 0)["S1"]))


@pytest.mark.quick
def test_a_verdict_is_robust_or_decided_by_the_assumption_that_flips_it():
    table, X, _ = _draw(40)
    j = [f["key"] for f in table].index("subject.use_dependent_rate")
    rate = X[:, j]

    def claim(verdict, effect):
        return {"claim": "c", "kind": "prediction", "verdict": verdict, "effect": effect}

    # The after-effect's sign flips at a rate of 0.04; the default (0.02) is below.
    flips = [[claim("holds" if r < 0.04 else "does not hold", 0.04 - r)] for r in rate]
    steady = [[claim("holds", 1.0 + 0.01 * r)] for r in rate]
    (r1,) = robustness.of_claims(flips, table, X[1:], "sobol", seed=0)
    assert not r1["robust"] and r1["decided_by"] == "subject.use_dependent_rate"
    assert abs(r1["split"]["at"] - 0.04) < 0.005 and not r1["split"]["above"]
    assert r1["effect_changes_sign"] and r1["top"][0]["name"] == "subject.use_dependent_rate"
    assert "decided by subject.use_dependent_rate" in robustness.label_text(r1, {})
    (r2,) = robustness.of_claims(steady, table, X[1:], "sobol", seed=0)
    assert r2["robust"] and r2["same_share"] == 1.0 and not r2["effect_changes_sign"]


def test_cli_refuses_models_options_without_models_and_a_malformed_range(tmp_path, capsys):
    for args, message in (
        (["--models-seed", "3"], "need --models N"),
        (["--models", "4", "--models-range", "subject.noise_sd"], "KEY=LOW,HIGH"),
        (["--models", "4", "--models-range", "subject.noise_sd=0.2,0.1"], "low <= high"),
    ):
        code, _, err = run_cli(capsys, "paper", *args, "--out", str(tmp_path / "o"))
        assert code == 2 and message in err, err
        assert not (tmp_path / "o").exists()


@pytest.mark.quick
def test_models_whose_person_cannot_point_are_set_apart_and_what_decides_it_named():
    table, X, _ = _draw(32)
    j = [f["key"] for f in table].index("subject.pointer_length")
    flagged_first = np.where(X[1:, j] > 0.2, 3, 0)  # long pointers diverge, say
    kept = robustness.plausible(flagged_first)
    assert kept.sum() == np.sum(X[1:, j] <= 0.2) and 0 < kept.sum() < 32
    why = robustness.rejected_by(X[1:], kept, table)
    assert why["name"] == "subject.pointer_length" and why["above"]  # rejected above it
    assert abs(why["at"] - 0.2) < 0.02 and why["agreement"] == 1.0
    assert robustness.rejected_by(X[1:], np.ones(32, bool), table) is None

    # The shares are over the plausible models only.
    def claim(ok):
        verdict = "reproduced" if ok else "differs from the source"
        return [{"claim": "c", "kind": "test", "verdict": verdict, "effect": 1.0 if ok else -1.0}]

    per_model = [claim(True)] + [claim(ok) for ok in kept]
    (r,) = robustness.of_claims(per_model, table, X[1:], "sobol", 0, kept=kept)
    assert r["same_share"] == 1.0 and r["robust"]
    (r,) = robustness.of_claims(per_model, table, X[1:], "sobol", 0)  # every model counted
    assert r["same_share"] == kept.mean() and not r["robust"]


@pytest.mark.quick
def test_a_split_of_verdicts_that_fall_by_chance_decides_nothing():
    """The best of 36 splits over 40 models finds some agreement by chance; the
    permutation test of that maximum keeps it from naming an assumption: of 20 sets of
    verdicts drawn at random, at most a fifth (5 % expected) beat chance at p < 0.05,
    while a verdict that flips at one assumption's value does by far."""
    table, X, _ = _draw(40)
    rng = np.random.default_rng(11)
    beaten = 0
    for _ in range(20):
        same = rng.random(40) < 0.6
        _, best = robustness.best_split(X[1:], same)
        beaten += robustness.split_p_value(X[1:], same, best["agreement"], 0, 60) < 0.05
    assert beaten <= 4
    j = [f["key"] for f in table].index("subject.feedback_delay")
    same = X[1:, j] < 0.05
    k, best = robustness.best_split(X[1:], same)
    assert k == j and robustness.split_p_value(X[1:], same, best["agreement"], 0, 60) < 0.02

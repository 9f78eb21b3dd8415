"""``absynth tune`` through a learning protocol: known answers of the loss and its gradient.

A protocol of one trial is the plain single-reach problem of a naive subject
(``run.familiarisation = 0``; a protocol simulates its own practice). A loss on a wash-out
(k = 0 for every row) depends on the gains only through what the subject learnt
under them: with learning switched off its gradient is exactly zero, with the
literature's rates it is not.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from absynth.study.commands.tune_problem import Problem
from absynth.study.config import sweep_file

BASE = """
[run]
name = "tp"
repetitions = 1
[sim]
duration = 0.2
[controller]
k = 1.0
eps = 0.0
C = [[0, 1, 0, 3]]
[targets]
points = [[0.10, 0.30, -0.20]]
[tune]
free = ["controller.k", "controller.eps"]
gradient = "forward"
[tune.loss]
constraint = 100.0
"""
WASHOUT = """
[protocol]
[[protocol.blocks]]
name = "exposure"
[[protocol.blocks]]
name = "washout"
k = 0.0
"""


def _loss_and_grad(text, overrides=()):
    spec = sweep_file.loads(text, overrides)
    problem = Problem(spec)
    sc, axes = problem.batch()
    refs = problem.references(sc, axes)
    theta = {n: jnp.asarray(v, jnp.float32) for n, v in problem.theta0.items()}
    total, terms, grad = problem.value_and_grad(theta, sc, axes, refs)
    return float(total), {n: float(g) for n, g in grad.items()}, int(terms["diverged"])


def _loss(text):
    spec = sweep_file.loads(text)
    problem = Problem(spec)
    sc, axes = problem.batch()
    refs = problem.references(sc, axes)
    theta = {n: jnp.asarray(v, jnp.float32) for n, v in problem.theta0.items()}
    total, terms = problem.evaluate(theta, sc, axes, refs)
    return float(total), {k: float(terms[k]) for k in ("hand_path", "energy", "constraint")}


@pytest.mark.slow
def test_a_protocol_of_one_trial_is_the_single_reach_problem():
    plain, terms_plain = _loss(
        BASE.replace("repetitions = 1\n", "repetitions = 1\nfamiliarisation = 0\n")
    )
    one, terms_one = _loss(BASE.replace("[tune]\n", "[protocol]\ntrials = 1\n[tune]\n"))
    assert terms_plain["energy"] > 0 and terms_plain["constraint"] > 0  # a loss with content
    assert one == pytest.approx(plain, rel=1e-5)
    for k, v in terms_plain.items():
        assert terms_one[k] == pytest.approx(v, rel=1e-4, abs=1e-9), k


@pytest.fixture(scope="module")
def washout():
    text = BASE.replace("[tune]\n", WASHOUT + '[tune]\nblocks = ["washout"]\n')
    return text


@pytest.mark.slow
def test_a_washout_loss_feels_the_gains_only_through_learning(washout):
    off = [  # both learners
        "subject.learning_rate_fast=0.0",
        "subject.learning_rate_slow=0.0",
        "subject.use_dependent_rate=0.0",
    ]
    _, g_off, bad_off = _loss_and_grad(washout, off)
    _, g_on, bad_on = _loss_and_grad(washout)
    assert bad_off == bad_on == 0
    assert g_off["k"] == 0.0 and g_off["eps"] == 0.0
    assert abs(g_on["k"]) > 1e-4  # the after-effect of what was learnt under k
    assert np.isfinite(g_on["eps"])

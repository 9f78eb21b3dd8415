"""The subject shows the coordination it is given: identification recovers its built-in
coupling in transparent mode, with the default exo (friction, compensation errors, noise).

Three built-in q2-q4 synergies, 8 pointings each, one batch. The steepest is
not recovered since the subject's reflexes got their physiological 50 ms delay
(q3-q4 edges it out, 0.900 against 0.897 at 2 s): a strict xfail, so that the
model that recovers it turns this test red until the mark goes. Couplings
through q1 or q3 are not recovered (docs/subject_ablation.md says why); they
are not claimed here.
"""

import numpy as np
import pytest

from absynth.sim import batch, metrics, rollout
from absynth.study import identify

SYNERGIES = ([0.0, 0.75, 0.0, 1.0], [0.0, 0.5, 0.0, 1.0], [0.0, 1.2, 0.0, 1.0])
POINTINGS = 8
SLOPE_TOLERANCE = 0.10  # the subject issue's bar: within 10 % of the built-in ratio


@pytest.fixture(scope="module")
def transparent_reaches(plant):
    engine = batch.Engine(plant, rollout.SimConfig(duration=1.5), log=None)
    n = len(SYNERGIES) * POINTINGS
    sc = rollout.make_scenario(plant)
    synergy = np.repeat(np.asarray(SYNERGIES), POINTINGS, axis=0)
    seeds = np.tile(np.arange(POINTINGS, dtype=np.uint32) * 7919 + 1, len(SYNERGIES))
    sc = sc._replace(subject=sc.subject._replace(synergy=synergy), seed=seeds)
    axes = batch.unbatched(sc)
    axes = axes._replace(subject=axes.subject._replace(synergy=0), seed=0)
    out = engine.run("outcome", sc, axes)
    assert out.hand.shape[0] == n
    return out


STEEP = pytest.mark.xfail(
    strict=True, reason="with a 50 ms reflex delay q3-q4 is as linear (docs/subject_ablation.md)"
)


@pytest.mark.parametrize(
    "k", [0, 1, pytest.param(2, marks=STEEP)], ids=[f"{-c[1] / c[3]:g}" for c in SYNERGIES]
)
def test_identification_recovers_the_built_in_synergy(transparent_reaches, k):
    sums, c = transparent_reaches.sums, SYNERGIES[k]
    part = type(sums)(*(np.asarray(x)[k * POINTINGS : (k + 1) * POINTINGS] for x in sums))
    assert not part.diverged.any()
    best = identify.most_linear_pair(metrics.velocity_covariance(metrics.pooled(part)))
    built_slope = -c[1] / c[3]
    assert tuple(best["pair"]) == (2, 4), (c, best)
    assert abs(best["slope"] - built_slope) <= SLOPE_TOLERANCE * abs(built_slope), (c, best)

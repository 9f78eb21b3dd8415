"""The uncontrolled-manifold split of joint variance (``absynth.study.analysis.variability``),
on postures whose structure is known: deviations along the arm's null direction, across
it, or isotropic."""

import numpy as np
import pytest

from absynth.sim import subject
from absynth.study.analysis import reachability, variability

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second

SUBJECT = subject.healthy()
ARM = reachability.ArmKinematics(SUBJECT)
Q0 = np.asarray(SUBJECT.start_posture, float)


def _frame():
    """The pointer's null direction and a basis of its orthogonal complement at Q0."""
    _, J = ARM.kinematics(Q0)
    v = np.linalg.svd(J)[2]
    return v[-1], v[:3]


def _postures(deviations):
    """(phases = 1, trials, 4) postures Q0 + deviations."""
    return (Q0 + deviations)[None]


def test_deviations_along_the_null_direction_are_all_uncontrolled_manifold_variance():
    n, _ = _frame()
    eps = np.random.default_rng(0).normal(0.0, 1e-3, 12)
    u = variability.ucm(ARM, _postures(eps[:, None] * n))["reach"]
    assert u["v_ucm"] == pytest.approx(np.var(eps, ddof=1), rel=1e-3)
    assert u["r_v"] > 1e3 and u["low"] > 1e3


def test_deviations_across_it_are_all_orthogonal_variance():
    _, rows = _frame()
    eps = np.random.default_rng(1).normal(0.0, 1e-3, (12, 3))
    u = variability.ucm(ARM, _postures(eps @ rows))["reach"]
    assert u["v_ort"] == pytest.approx(np.sum(np.var(eps, axis=0, ddof=1)) / 3, rel=1e-6)
    assert u["r_v"] < 1e-3 and u["high"] < 1e-3


def test_isotropic_deviations_have_no_structure_and_the_interval_is_reproducible():
    d = np.random.default_rng(2).normal(0.0, 1e-3, (400, 4))
    u = variability.ucm(ARM, _postures(d), seed=3)["reach"]
    assert 0.8 < u["r_v"] < 1.25 and u["low"] < 1.0 < u["high"]
    assert variability.ucm(ARM, _postures(d), seed=3)["reach"] == u


def test_too_few_trials_give_no_interval_and_identical_trials_no_ratio():
    n, _ = _frame()
    two = variability.ucm(ARM, _postures(np.outer([1e-3, -1e-3], n)))["reach"]
    assert two["n"] == 2 and two["low"] is None and two["high"] is None
    same = variability.ucm(ARM, _postures(np.zeros((5, 4))))["reach"]
    assert same["v_ucm"] == same["v_ort"] == 0.0 and same["r_v"] is None


def test_postures_are_taken_at_shares_of_each_trials_own_duration():
    dt, t = 0.01, np.arange(200) * 0.01
    rates = np.array([[0.1, -0.2, 0.3, 0.4], [0.2, 0.1, -0.1, 0.0]])  # rad/s
    arm_q = t[None, :, None] * rates[:, None, :]  # two ramps
    durations = np.array([1.0, 1.5])
    at = variability.at_phases(arm_q, durations, dt, phases=[0.5, 1.0])
    expected = np.array([[p * d * r for d, r in zip(durations, rates)] for p in (0.5, 1.0)])
    np.testing.assert_allclose(at, expected, atol=1e-12)

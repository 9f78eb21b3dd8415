"""``absynth sensitivity``: local derivatives against central differences in float64, and the
dataset's labels; global indices (SALib) of a function whose indices are known."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.study.commands import sensitivity
from absynth.study.config.schema import ConfigError

CONFIG = """
[run]
name = "sens"
repetitions = 1
[sim]
duration = 0.2
[controller]
k = 1.0
C = [[0, 1, 0, 3]]
[plant]
encoder_resolution = 1e-12   # the quantiser off: central differences need a smooth rollout
[targets]
points = [[0.10, 0.30, -0.20]]
"""
CHOSEN = ["controller.k", "controller.C", "subject.height", "subject.synergy_stiffness"]


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sens") / "sens.toml"
    path.write_text(CONFIG)
    return path


@pytest.mark.slow
def test_local_derivatives_equal_central_differences(config_file):
    """Every default outcome (movement time included: its threshold crossings are
    interpolated) against central differences, through controlled and reference reach."""
    from absynth.sim import plant as plant_lib

    with jax.enable_x64(True):
        spec, _ = sensitivity.nominal_spec(config_file)
        J, y, x0, chosen, mode, flags = sensitivity.local(
            spec, sensitivity.DEFAULT_OUTPUTS, CHOSEN, gradient="forward"
        )
        plant = plant_lib.build_plant(dt=spec.sim["control_dt"])
        sc, axes = sensitivity.nominal_scenarios(spec, plant)  # as local() runs it
        sc = jax.tree_util.tree_map(jnp.asarray, sc)
        # The differences from the same compiled program's values (no second program)
        f = sensitivity.derivative_function(
            plant, sensitivity.sim_config(spec), sc, axes, sensitivity.DEFAULT_OUTPUTS, chosen, mode
        )
        value = lambda x: np.asarray(f(jnp.asarray(x))[1][0])  # noqa: E731
        np.testing.assert_array_equal(value(x0), y)  # the program local() ran
        fd = np.zeros_like(J)
        for i in range(len(chosen)):
            e = np.zeros(len(x0))
            e[i] = h = 1e-5 * max(abs(x0[i]), 1.0)
            fd[:, i] = (value(x0 + e) - value(x0 - e)) / (2 * h)
    names = [c[0] for c in chosen]
    assert mode == "forward" and names[0] == "controller.k" and len(names) == 7
    # counted, not hidden: none diverged (it would refuse) or oscillated at the nominal point
    assert set(flags) == {"diverged", "unstable", "unfinished"} and not flags["diverged"]
    assert not flags["unstable"], flags
    # The field sees C only through its row space: y(C) = y(s C), so sum_j C_j dy/dC_j = 0.
    c = [i for i, n in enumerate(names) if n.startswith("controller.C")]
    euler = J[:, c] @ x0[c]
    assert np.all(np.abs(euler) <= 1e-6 * np.abs(J[:, c]).max(axis=1)), euler
    assert np.all(np.abs(fd).max(axis=1) > 0)  # every outcome depends on one of them
    scale = np.abs(fd).max(axis=1, keepdims=True)
    err = np.abs(J - fd) / (1e-3 * np.abs(fd) + 1e-3 * scale)  # <= 1: rtol and atol of 1e-3
    assert np.all(err <= 1.0), (J, fd)


@pytest.mark.quick
def test_the_dataset_is_labelled_with_units_and_elasticities():
    J = np.array([[2.0, 0.5], [0.0, -1.0]])
    y, x0 = np.array([4.0, 2.0]), np.array([2.0, 0.0])
    chosen = [
        ("controller.k", "controller", "k", (), "N m s/rad", 2.0),
        ("controller.eps", "controller", "eps", (), "-", 0.0),
    ]
    ds = sensitivity.dataset(J, y, x0, chosen, ("mean_power", "cuff_force"), {})
    assert ds["derivative"].dims == ("output", "parameter")
    assert list(ds["output_unit"].values) == ["W", "N"]
    assert list(ds["parameter_unit"].values) == ["N m s/rad", "-"]
    assert float(ds["elasticity"].sel(output="mean_power", parameter="controller.k")) == 1.0
    assert np.isnan(float(ds["elasticity"].sel(output="mean_power", parameter="controller.eps")))
    # p = 0: the effect per tenth of p's allowed range (eps: [0, 1]), relative to y.
    effect = float(ds["relative_effect"].sel(output="cuff_force", parameter="controller.eps"))
    assert effect == pytest.approx(-1.0 * 0.1 / 2.0)


@pytest.mark.quick
def test_bad_requests_are_refused_with_what_is_allowed(config_file, tmp_path):
    with pytest.raises(ConfigError, match="--outputs speed: not an outcome; one of"):
        sensitivity.check_outputs(["speed"])
    with pytest.raises(ConfigError, match="matches no parameter"):
        spec, _ = sensitivity.nominal_spec(config_file)
        sensitivity.select([("controller.k", "controller", "k", (), "", 1.0)], ["subject.hieght"])
    axis = tmp_path / "axis.toml"
    axis.write_text(CONFIG.replace("k = 1.0", "k = [0.5, 1.0]"))
    with pytest.raises(ConfigError, match="controller.k: an axis; sensitivity runs at one"):
        sensitivity.nominal_spec(axis)


ISHIGAMI_A, ISHIGAMI_B = 7.0, 0.1


def _ishigami(X):
    x1, x2, x3 = X.T
    y = np.sin(x1) + ISHIGAMI_A * np.sin(x2) ** 2 + ISHIGAMI_B * x3**4 * np.sin(x1)
    return {"y": y}


@pytest.mark.quick
def test_sobol_indices_of_the_ishigami_function():
    """The path global runs take (draw, evaluate, analyse) on a function with known
    indices (Ishigami & Homma 1990; a = 7, b = 0.1: S1 = .314, .442, 0; ST = .558, .442, .244)."""
    from absynth.study.commands import global_sensitivity as gs

    problem = {
        "num_vars": 3,
        "names": ["x1", "x2", "x3"],
        "bounds": [[-np.pi, np.pi]] * 3,
        "dists": ["unif"] * 3,
    }
    _, _, result = gs.global_indices(problem, _ishigami, "sobol", 4096, seed=3)
    r = result["y"]
    np.testing.assert_allclose(r["S1"], [0.314, 0.442, 0.0], atol=0.03)
    np.testing.assert_allclose(r["ST"], [0.558, 0.442, 0.244], atol=0.03)
    assert np.all(r["ST_conf"] > 0) and np.all(r["ST_conf"] < 0.05)
    # Morris ranks x1 and x2 above x3's mean effect, and x3 interacts (sigma > mu*).
    _, _, m = gs.global_indices(problem, _ishigami, "morris", 200, seed=3)
    mu = m["y"]["mu_star"]
    assert mu[1] > mu[2] and m["y"]["sigma"][2] > 0


@pytest.mark.quick
def test_a_population_becomes_the_global_factors():
    from absynth.study.commands import global_sensitivity as gs

    raw = {"n": 4, "seed": 1, "vary": {"feedback_delay": [0.03, 0.06]}}
    problem = gs.factors(raw, {})
    assert problem["names"] == ["height", "mass", "feedback_delay"]
    (hlo, hhi), (mlo, mhi), delay = problem["bounds"]
    assert 1.50 < hlo < 1.62 and 1.80 < hhi < 1.92 and 45 < mlo < 62 and 100 < mhi < 125
    assert delay == [0.03, 0.06]
    X = np.array([[1.7, 70.0, 0.04], [1.8, 80.0, 0.05]])
    cfg = gs.sweep_config({"subject": {"population": raw}, "run": {"name": "s"}}, problem, X)
    assert cfg["subject"]["height"] == [1.7, 1.8] and "population" not in cfg["subject"]
    assert cfg["zip"] == [{"keys": ["subject.height", "subject.mass", "subject.feedback_delay"]}]


def test_a_sample_without_a_value_is_refused_not_analysed(tmp_path):
    """A diverged transparent reference leaves its sample's metrics NaN; SALib turns
    one NaN into indices of 0 for every factor, so the outcomes refuse it instead."""
    import xarray as xr

    from absynth.store import datasets
    from absynth.study.commands import global_sensitivity as gs

    def write(reference_diverged, value):
        ds = xr.Dataset(
            {
                "constraint_residual": (("point", "rep"), np.array([[0.3, 0.3], [value, 0.2]])),
                "diverged": (("point", "rep"), np.zeros((2, 2), bool)),
                "reference_diverged": (
                    ("point", "rep"),
                    np.array([[False, False], [reference_diverged, False]]),
                ),
            }
        )
        path = tmp_path / f"m{int(reference_diverged)}{value}.nc"
        path.write_bytes(datasets.to_netcdf(ds))
        return path

    ok = gs.outcomes(write(False, 0.25), ["constraint_residual"])["constraint_residual"]
    np.testing.assert_allclose(ok, [0.3, 0.225])
    with pytest.raises(ConfigError, match="1 of the sampled transparent references diverged"):
        gs.outcomes(write(True, np.nan), ["constraint_residual"])
    with pytest.raises(ConfigError, match="constraint_residual: 1 samples have no value"):
        gs.outcomes(write(False, np.nan), ["constraint_residual"])


def test_both_summaries_say_flagged_reaches_first():
    """Issue 54: the indices and derivatives of outcomes with unstable or unfinished
    reaches in them say so before any number."""
    import xarray as xr

    from absynth.study.commands import global_sensitivity

    ds = xr.Dataset(
        {"ST": (("output", "parameter"), [[0.5]]),
         "relative_effect": (("output", "parameter"), [[0.1]]),
         "value": (("output",), [1.0]), "output_unit": (("output",), ["W"])},
        coords={"output": ["mean_power"], "parameter": ["controller.k"]},
        attrs={"samples": 8, "reaches": 4, "unstable_rollouts": 3, "unfinished_reaches": 2},
    )  # fmt: skip
    first = global_sensitivity.summary(ds, "sobol", "run").strip().splitlines()[0]
    assert first.startswith("flagged sampled rollouts: 3 unstable"), first
    first = sensitivity.summary(ds, "forward", 1.0, "run").strip().splitlines()[0]
    assert first.startswith("flagged reaches at the nominal point (of 4): 2 unfinished"), first

"""ABLE's field is accepted only where its sampled loop (the 1 kHz controller, the exo
behind the cuffs, the arm) converges with a 6 dB gain margin; every accepted gain
converges in the physics step at that control period; a run that oscillates anyway
is flagged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import metrics, rollout
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.types import SimConfig
from absynth.study.analysis import sampled_field

C = [[0.0, 1.0, 0.0, 3.0]]
DT = plant_lib.DEFAULT_DT
# A noiseless subject, so that the flag reads the field's oscillation, not the noise's.
QUIET = subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0, duration_cv=0.0, aim_sd=0.0)


@pytest.fixture(scope="module")
def plant():
    return plant_lib.build_plant(dt=DT)


def _run(plant, substeps, ks):
    cfg = SimConfig(duration=1.5, substeps=substeps)

    def one(k):
        sc = rollout.make_scenario(plant, k=k, C=C, subject=QUIET)
        m = metrics.outcome_metrics(rollout.rollout(plant, cfg, sc), cfg, DT)
        return {name: m[name] for name in ("constraint_residual", "mean_power", "unstable")}

    out = jax.jit(jax.vmap(one))(jnp.asarray(ks, jnp.result_type(float)))
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def largest():
    return float(sampled_field.accepted_gains([(QUIET, plant_lib.default_params())], [C], DT)[0, 0])


@pytest.fixture(scope="module")
def fine(plant, largest):
    """A quarter of the control period per physics step: the accepted gain, and 0.9 and
    1.5 times the critical one."""
    critical = largest * sampled_field.GAIN_MARGIN
    return _run(plant, 4, [largest, 0.9 * critical, 1.5 * critical])


def test_the_largest_accepted_gain_converges_in_the_physics_step(plant, largest, fine):
    """At ABLE's 1 ms control period and the largest gain the check accepts, one physics
    step per update against four changes the residual and the power by at most 2 %
    (the issue's bound, fixed before the data; benchmarks/physics_convergence.py
    measured at most 0.8 % over both ANSUR extremes and three couplings)."""
    coarse = _run(plant, 1, [largest])
    for name in ("constraint_residual", "mean_power"):
        a, b = coarse[name][0], fine[name][0]
        assert abs(a - b) <= 0.02 * abs(b), (name, a, b)
    assert not coarse["unstable"][0] and not fine["unstable"][0]


def test_the_sampled_loop_predicts_where_the_simulated_field_stops_converging(fine):
    """The linear sampled-data loop's critical gain brackets the simulation's onset: at
    0.9 of it the field converges, at 1.5 it oscillates and is flagged (measured: the
    onset between 0.95 and 1.2 of it over the ANSUR extremes and three couplings, and
    between 1.25 and 1.5 for this C on the default subject, where the reach's change
    of posture, which the loop linearised at rest does not see, delays it; the
    rigid-coupling bound it replaced was 2.1 times the onset for the heaviest)."""
    assert not fine["unstable"][1]
    assert fine["unstable"][2]


def test_the_loop_bound_is_the_exos_not_the_arms():
    """A heavier arm barely raises the bound: behind the cuffs' springs the field acts on
    the exo first (the rigid-coupling bound grew with the arm's inertia 2.5-fold from
    the lightest to the heaviest ANSUR subject; the loop's grows by less than 40 %)."""
    pp = plant_lib.default_params()
    light = QUIET._replace(height=1.52, mass=52.0, female=1.0)
    heavy = QUIET._replace(height=1.87, mass=111.0, female=0.0)
    b_light, b_heavy = sampled_field.accepted_gains([(light, pp), (heavy, pp)], [C], DT)[:, 0]
    assert b_light < b_heavy < 1.4 * b_light


def test_a_sweep_above_the_bound_is_refused(capsys, tmp_path, largest):
    from conftest import run_cli

    cfg = tmp_path / "k.toml"
    cfg.write_text(
        "[run]\nname = 'k'\n[sim]\nduration = 0.5\n[controller]\n"
        f"k = [1.0, {2 * largest:.1f}]\nC = [[0, 1, 0, 3]]\n"
    )
    status, _, err = run_cli(capsys, "sweep", str(cfg), "--dry-run")
    assert status == 2 and "above what ABLE's field can impose" in err, err
    assert "robot's limit" in err and "sim.control_dt = " in err, err
    assert len(err.strip().splitlines()) == 1


def test_simulate_above_the_bound_advises_only_what_it_can_set(capsys):
    from conftest import run_cli

    status, _, err = run_cli(capsys, "simulate", "--k", "300")
    assert status == 2 and "above what ABLE's field" in err and err.strip().endswith("lower k")
    assert "control_dt" not in err  # simulate has no flag for the period


def test_no_key_skips_the_gain_check_and_every_start_posture_is_checked(capsys, tmp_path):
    """Issue 54: check_reachability = false skipped the gain check (k = 300 ran, -20 W),
    and a start_posture axis was checked on its first posture only (the second, with
    the elbow 0.8 rad more open, takes 19 N m s/rad where the first takes 26)."""
    from conftest import run_cli

    q = np.asarray(subj.healthy().start_posture, float)
    opened = (q + np.array([0.0, 0.0, 0.0, -0.8])).tolist()
    cases = {
        "skip": "k = 300.0\n[targets]\ncheck_reachability = false\n",
        "posture": f"k = 22.0\n[subject]\nstart_posture = [{q.tolist()}, {opened}]\n",
    }
    for name, body in cases.items():
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(
            f"[run]\nname = '{name}'\n[sim]\nduration = 0.5\n[controller]\n"
            f"C = [[0, 0.75, 0, 1]]\n{body}"
        )
        status, _, err = run_cli(capsys, "sweep", str(cfg), "--dry-run")
        assert status == 2 and "above what ABLE's field" in err, (name, err)
    assert "(subject 1 of 2 distinct)" in err and ": 19 for C" in err, err


def test_an_experiments_gain_refusal_names_the_block_whose_own_c_it_exceeds(tmp_path):
    """A block at k = 150 on C = [1 0 0 0] (its bound ~169) beside one at k = 24 on the
    natural C (~26) is fine; k = 28 on the natural C is refused naming that block, not
    the block of the larger gain with another block's C."""
    from absynth.study.commands import experiment
    from absynth.study.config import experiment_file, experiment_spec, grid
    from absynth.study.config.schema import ConfigError

    def load(k_natural):
        path = tmp_path / f"g{k_natural}.toml"
        path.write_text(
            '[experiment]\nname = "g"\n[run]\nrepetitions = 2\n'
            "[targets]\npoints = [[0.10, 0.30, -0.20]]\n"
            '[[blocks]]\nname = "baseline"\nk = 0.0\nC = "identified"\nidentify = true\n'
            '[[blocks]]\nname = "wide"\nk = 150.0\nC = [[1.0, 0.0, 0.0, 0.0]]\n'
            f'[[blocks]]\nname = "natural"\nk = {k_natural}\nC = [[0.0, 0.75, 0.0, 1.0]]\n'
        )
        exp = experiment_file.load(path)
        return exp, grid.make_plan(experiment_spec.protocol_spec(exp), check=lambda s, t: [""])

    experiment.check_block_gains(*load(24.0), DT)
    with pytest.raises(ConfigError, match=r"^blocks\.natural\.k = 28 N m s/rad: above"):
        experiment.check_block_gains(*load(28.0), DT)

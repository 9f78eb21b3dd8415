"""The explicit constraint field is accepted only where it converges in dt, and a run
that oscillates anyway is flagged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import metrics, rollout
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.types import SimConfig
from absynth.study.analysis import reachability

C = [[0.0, 1.0, 0.0, 3.0]]
DT = plant_lib.DEFAULT_DT
CFG = SimConfig(duration=1.5)
# A noiseless subject: halving dt must not also redraw its noise.
QUIET = subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0, duration_cv=0.0, aim_sd=0.0)


def _run(dt, ks):
    plant = plant_lib.build_plant(dt=dt)

    def one(k):
        sc = rollout.make_scenario(plant, k=k, C=C, subject=QUIET)
        out = rollout.rollout(plant, CFG, sc)
        m = metrics.outcome_metrics(out, CFG, dt)
        return {name: m[name] for name in ("constraint_residual", "mean_power", "unstable")}

    out = jax.jit(jax.vmap(one))(jnp.asarray(ks, jnp.result_type(float)))
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def largest():
    return reachability.stable_gain(QUIET, C, DT)


@pytest.fixture(scope="module")
def at_dt(largest):
    return _run(DT, [1.0, largest, 1000.0])


def test_the_largest_accepted_gain_converges_in_dt(largest, at_dt):
    """At the default dt and the largest gain the checks accept, halving dt changes the
    residual and the power by less than 15 % (the explicit step's own error at
    k dt / m_eff = 1; measured 2026-12-21)."""
    half = _run(DT / 2, [1.0, largest, 1000.0])
    for name in ("constraint_residual", "mean_power"):
        a, b = at_dt[name][1], half[name][1]
        assert abs(a - b) <= 0.15 * abs(b), (name, a, b)
    assert not at_dt["unstable"][:2].any() and not half["unstable"][:2].any()


def test_a_gain_far_above_the_bound_is_flagged_unstable(at_dt):
    """k = 1000 at 1 ms (k dt / m_eff ~ 12): bounded, not diverged, but flagged."""
    assert at_dt["unstable"][2]


def test_a_sweep_above_the_bound_is_refused(capsys, tmp_path, largest):
    from conftest import run_cli

    cfg = tmp_path / "k.toml"
    cfg.write_text(
        "[run]\nname = 'k'\n[sim]\nduration = 0.5\n[controller]\n"
        f"k = [1.0, {2 * largest:.1f}]\nC = [[0, 1, 0, 3]]\n"
    )
    status, _, err = run_cli(capsys, "sweep", str(cfg), "--dry-run")
    assert status == 2 and "above the stable gain" in err and "sim.dt to" in err, err
    assert len(err.strip().splitlines()) == 1


def test_simulate_above_the_bound_advises_only_what_it_can_set(capsys):
    from conftest import run_cli

    status, _, err = run_cli(capsys, "simulate", "--k", "300")
    assert status == 2 and "above the stable gain" in err and err.strip().endswith("lower k")
    assert "sim.dt to" not in err  # simulate has no flag for the period


def test_no_key_skips_the_gain_check_and_every_start_posture_is_checked(capsys, tmp_path):
    """Issue 54: check_reachability = false skipped the gain check (k = 300 ran, -20 W),
    and a start_posture axis was checked on its first posture only (the second, with
    the elbow 0.8 rad more open, takes 44 N m s/rad where the first takes 77)."""
    from conftest import run_cli

    q = np.asarray(subj.healthy().start_posture, float)
    opened = (q + np.array([0.0, 0.0, 0.0, -0.8])).tolist()
    cases = {
        "skip": "k = 300.0\n[targets]\ncheck_reachability = false\n",
        "posture": f"k = 60.0\n[subject]\nstart_posture = [{q.tolist()}, {opened}]\n",
    }
    for name, body in cases.items():
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text(
            f"[run]\nname = '{name}'\n[sim]\nduration = 0.5\n[controller]\n"
            f"C = [[0, 0.75, 0, 1]]\n{body}"
        )
        status, _, err = run_cli(capsys, "sweep", str(cfg), "--dry-run")
        assert status == 2 and "above the stable gain" in err, (name, err)
    assert "(subject 1 of 2 distinct)" in err and ", 44 for C" in err, err


def test_an_experiments_gain_refusal_names_the_block_whose_own_c_it_exceeds(tmp_path):
    """A block at k = 200 on C = [1 0 0 0] (its bound ~287) beside one at k = 70 on the
    natural C (~77) is fine; k = 80 on the natural C is refused naming that block, not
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
            '[[blocks]]\nname = "wide"\nk = 200.0\nC = [[1.0, 0.0, 0.0, 0.0]]\n'
            f'[[blocks]]\nname = "natural"\nk = {k_natural}\nC = [[0.0, 0.75, 0.0, 1.0]]\n'
        )
        exp = experiment_file.load(path)
        return exp, grid.make_plan(experiment_spec.protocol_spec(exp), check=lambda s, t: [""])

    experiment.check_block_gains(*load(70.0), DT)
    with pytest.raises(ConfigError, match=r"^blocks\.natural\.k = 80 N m s/rad: above"):
        experiment.check_block_gains(*load(80.0), DT)

"""The command line: what a user types, what comes back, and how bad input is refused."""

import json
import os
import subprocess
import sys

import pytest

from absynth.sim.metrics import METRIC_NAMES


def absynth(*args, timeout=600):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
        [sys.executable, "-m", "absynth", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def test_simulate_json_prints_every_metric_on_the_last_line():
    r = absynth("simulate", "--k", "1", "--C", "0,1,0,3", "--duration", "1.5", "--json")
    assert r.returncode == 0, r.stderr
    values = json.loads(r.stdout.strip().splitlines()[-1])
    assert list(values) == list(METRIC_NAMES)
    assert values["diverged"] is False
    assert values["mean_power"] < 0  # a purely dissipative field dissipates
    assert values["hand_path_dev_rms"] > 0  # measured against the transparent reach


def test_simulate_table_names_units():
    r = absynth("simulate", "--duration", "0.5")
    assert r.returncode == 0, r.stderr
    assert "hand_path_dev_rms" in r.stdout and "transparent" in r.stdout
    assert "N m s/rad" in r.stdout


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--eps", "1.5"], "--eps 1.5: must be in [0, 1]"),
        (["--k", "-1"], "--k -1: must be a gain >= 0"),
        (["--C", "0,1,0"], "--C '0,1,0': each row needs 4 entries"),
        (["--C", "0,1,0,3;0,2,0,6"], "full row rank"),
        (["--C", "1,0,0,0;0,1,0,0;0,0,1,0;0,0,0,1"], "1 to 3 rows"),
        (["--target", "0.1,0.2"], "--target '0.1,0.2': expected 3"),
        (["--subject", "athlete"], "invalid choice: 'athlete'"),
        (["--duration", "0.555"], "--duration 0.555"),
    ],
)
def test_bad_flags_exit_2_and_name_the_flag(flags, message):
    r = absynth("simulate", *flags, timeout=120)
    assert r.returncode == 2
    assert message in r.stderr


def test_help_teaches_every_command():
    r = absynth("--help", timeout=60)
    assert r.returncode == 0
    for command in ("simulate", "sweep", "tune", "report", "paper", "bench"):
        assert command in r.stdout
    r = absynth("bench", "--", "--help", timeout=120)
    assert r.returncode == 0 and "--baseline-batch" in r.stdout

"""Shared test set-up: strict JAX, a persistent compile cache, one plant per session.

Strict: implicit rank promotion raises in all of absynth's code (MJX's own
stages, which rely on it, run under ``dynamics._mjx_shapes``); tests that compare
with finite differences or MuJoCo C switch float64 on themselves.
"""

import os
from pathlib import Path

import jax
import pytest

CACHE = Path(
    os.environ.setdefault("ABSYNTH_JAX_CACHE", str(Path(__file__).parent.parent / ".jax_cache"))
)

from absynth import jaxenv  # noqa: E402

jaxenv.enable_compilation_cache(CACHE)
jax.config.update("jax_numpy_rank_promotion", "raise")
pytest_plugins = ["programs"]  # what each test compiles (tests/programs.py)


@pytest.fixture(scope="module")
def plan():
    """A 0.37 m min-jerk reach in 0.8 s from the origin (the subject's tests)."""
    import jax.numpy as jnp

    from absynth.sim import reach_plan

    return reach_plan.ReachPlan(
        start=jnp.array([0.0, 0.0, 0.0]), aim=jnp.array([0.1, 0.3, -0.2]), duration=jnp.array(0.8)
    )


@pytest.fixture(scope="session")
def plant():
    from absynth.sim.plant import build_plant

    return build_plant()


TINY_SWEEP = """
[run]
name = "tiny"
repetitions = 2
chunk_size = 3

[sim]
duration = 0.5

[controller]
k = [0.0, 1.0]
eps = [0.0, 0.8]
C = [[0, 1, 0, 3]]

[plant]
cuff_damping = [20.0, 1000.0]   # the second diverges: explicit 1 kHz steps of a stiff damper

[targets]
points = [[0.10, 0.30, -0.20], [0.05, 0.20, -0.10]]

[traces]
match = { k = 1.0, rep = 0 }
"""


@pytest.fixture(scope="session")
def tiny_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    path.write_text(TINY_SWEEP)
    return path


@pytest.fixture(scope="session")
def reference_run(tmp_path_factory):
    """A small uninterrupted sweep, in this process (shared by the sweep and report tests)."""
    from absynth.study.commands import sweep
    from absynth.study.config import sweep_file

    out = tmp_path_factory.mktemp("runs") / "ref"
    sweep.run(sweep_file.loads(TINY_SWEEP), out)
    return out


# Eight pointings, as the seed: enough that every statistical claim can pass or fail.
PAPER_POINTINGS = 8
PAPER_PRACTICE = 2  # practice trials per mode (the wash-out: a mode's block, 10 trials)


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """The seed's protocol, 1.5 s reaches, 2 practice trials a mode (shared by the paper
    and report tests)."""
    from absynth.study.commands import experiment

    out = tmp_path_factory.mktemp("paper") / "run"
    experiment.run(
        "healthy",
        out,
        [f"run.repetitions={PAPER_POINTINGS}", "sim.duration=1.5"],
        familiarisation=PAPER_PRACTICE,
    )
    return out


def run_cli(capsys, *args):
    """``(status, stdout, stderr)`` of ``absynth ARGS`` run in this process."""
    from absynth.cli import main

    try:
        status = main(list(args))
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    return status, out, err


def cli_env(**extra):
    """The environment of an ``absynth`` subprocess: CPU, unbuffered, no forced devices."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env.pop("XLA_FLAGS", None)
    return env | extra


def sweep_killed_after(config, out, file_name):
    """Run ``absynth sweep CONFIG --out OUT`` in a subprocess that SIGKILLs itself right
    after the chunk file ``file_name`` (e.g. ``chunk-00002.npz``) is on disk."""
    import subprocess
    import sys
    import textwrap

    driver = textwrap.dedent(f"""
        import os, signal, sys
        from absynth.store import rundir
        write = rundir.atomic_write_npz
        def dying_write(path, arrays):
            write(path, arrays)
            if path.name == {file_name!r}:
                os.kill(os.getpid(), signal.SIGKILL)
        rundir.atomic_write_npz = dying_write
        from absynth.cli import main
        sys.exit(main(["sweep", {str(config)!r}, "--out", {str(out)!r}]))
    """)
    return subprocess.run(
        [sys.executable, "-c", driver], capture_output=True, text=True, timeout=600, env=cli_env()
    )

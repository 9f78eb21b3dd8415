"""Shared test set-up: strict JAX, a persistent compile cache, one plant per session.

Strict: implicit rank promotion raises in all of absynth's code (MJX's own
stages, which rely on it, run under ``dynamics._mjx_shapes``); tests that compare
with finite differences or MuJoCo C switch float64 on themselves.
"""

import os
import shutil
import time
from pathlib import Path

import jax
import pytest

CACHE = Path(
    os.environ.setdefault("ABSYNTH_JAX_CACHE", str(Path(__file__).parent.parent / ".jax_cache"))
)
# The tests' sweeps record their step rates here, not in the user's own file.
os.environ.setdefault("ABSYNTH_RATES", str(CACHE.parent / ".pytest_cache" / "rates.json"))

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


def built_once(tmp_path_factory, name, build):
    """A run directory that ``build(path)`` writes once per test session, in whichever
    xdist worker asks first (the others wait for it); every caller gets its own copy,
    since tests write reports into it."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:  # one process: nothing to share
        out = tmp_path_factory.mktemp(name) / "run"
        build(out)
        return out
    shared = tmp_path_factory.getbasetemp().parent  # this session's, for all its workers
    built, done = shared / f"{name}-built" / "run", shared / f"{name}.done"
    try:
        os.close(os.open(shared / f"{name}.lock", os.O_CREAT | os.O_EXCL))
        mine = True
    except FileExistsError:
        mine = False
    if mine:
        try:
            build(built)
        except BaseException as e:
            done.write_text(f"{worker} failed: {e!r}")
            raise
        done.write_text("ok")
    else:
        while not done.exists():
            time.sleep(0.5)
        if done.read_text() != "ok":
            pytest.fail(f"the shared {name} run failed in another worker: {done.read_text()}")
    copy = tmp_path_factory.mktemp(name) / "run"
    shutil.copytree(built, copy)
    return copy


@pytest.fixture(scope="session")
def reference_run(tmp_path_factory):
    """A small uninterrupted sweep (shared by the sweep, resume and report tests)."""
    from absynth.study.commands import sweep
    from absynth.study.config import sweep_file

    return built_once(
        tmp_path_factory, "ref", lambda out: sweep.run(sweep_file.loads(TINY_SWEEP), out)
    )


# Eight pointings, as the seed: enough that every statistical claim can pass or fail.
PAPER_POINTINGS = 8
PAPER_PRACTICE = 2  # practice trials per mode (the wash-out: a mode's block, 10 trials)


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """The seed's protocol, 1.5 s reaches, 2 practice trials a mode (shared by the paper,
    experiment and report tests)."""
    from absynth.study.commands import experiment

    def build(out):
        experiment.run(
            "healthy",
            out,
            [f"run.repetitions={PAPER_POINTINGS}", "sim.duration=1.5"],
            familiarisation=PAPER_PRACTICE,
        )

    return built_once(tmp_path_factory, "paper", build)


# The files that take longest, first: xdist hands whole files to its workers in the order
# they come, and a long file handed out last leaves the other workers idle at the end.
LONGEST_FIRST = (
    "study/test_tune.py",
    "study/test_sensitivity.py",
    "study/test_tune_protocol.py",
    "study/test_tune_population.py",
    "sim/test_rollout.py",
    "study/test_protocol_sweep.py",
    "sim/test_learning.py",
    "study/test_sweep.py",
    "study/test_population.py",
    "study/test_paper.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}

    def order(item):
        path = item.path.as_posix()
        return next((i for name, i in rank.items() if path.endswith(name)), len(rank))

    items.sort(key=order)  # stable: the rest keep their order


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

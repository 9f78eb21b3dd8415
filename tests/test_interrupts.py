"""Ctrl-C: one line and exit 130 at any moment, never swallowed (issue 54, item 3)."""

import gc
import signal
import subprocess
import sys
import time

import pytest
from conftest import cli_env

from absynth import interrupts


def _interrupted(args, wait_for=None, after=0.0, timeout=240):
    """Start ``absynth ARGS``, SIGINT it ``after`` seconds after ``wait_for`` first shows in
    its stderr (None: after its start), and return ``(status, stderr)``."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "absynth", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
    )
    seen = []
    if wait_for is not None:
        for line in proc.stderr:
            seen.append(line)
            if wait_for in line:
                break
    time.sleep(after)
    proc.send_signal(signal.SIGINT)
    rest = proc.communicate(timeout=timeout)[1]
    return proc.returncode, "".join(seen) + rest


def _last_line(err):
    return [line for line in err.splitlines() if line.strip()][-1]


def test_ctrl_c_while_jax_imports_is_one_line_and_status_130(tmp_path):
    status, err = _interrupted(["sweep", "sweeps/quickstart.toml", "--out", str(tmp_path / "o")],
                               after=0.6)  # fmt: skip
    assert status == 130, err
    assert "Traceback" not in err and _last_line(err).startswith("absynth"), err
    assert "interrupted" in _last_line(err)


@pytest.mark.slow  # a sweep in a subprocess, compiled cold in CI
def test_ctrl_c_mid_run_is_one_line_naming_the_resume_and_status_130(tmp_path):
    out = tmp_path / "o"
    status, err = _interrupted(
        ["sweep", "sweeps/quickstart.toml", "--out", str(out), "--set", "run.repetitions=400"],
        wait_for="rollouts",
        after=0.5,
    )
    assert status == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert _last_line(err) == (
        f"absynth sweep: interrupted; the chunks written so far are kept: absynth sweep "
        f"--resume {out}"
    )


@pytest.mark.quick
def test_an_interrupt_a_gc_callback_would_swallow_is_raised_at_the_next_check():
    caught = {}

    def callback(phase, info):  # stands for JAX's, which frees XLA buffers
        if phase == "start" and "frame" not in caught:
            caught["frame"] = sys._getframe()

    gc.callbacks.append(callback)
    try:
        gc.collect()
    finally:
        gc.callbacks.remove(callback)
    gc.callbacks.append(callback)  # the handler asks gc.callbacks whose frame it is in
    try:
        interrupts.running()
        interrupts.on_sigint(signal.SIGINT, caught["frame"])  # inside the callback: kept
        assert interrupts.pending()
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
        interrupts.running()
        with pytest.raises(KeyboardInterrupt):  # anywhere else: raised where it lands
            interrupts.on_sigint(signal.SIGINT, sys._getframe())
        interrupts.finished()
        interrupts.on_sigint(signal.SIGINT, sys._getframe())  # after the command: nothing
        interrupts.check()
    finally:
        gc.callbacks.remove(callback)
        interrupts._STATE.update(phase="starting", pending=False)


@pytest.mark.quick
def test_a_run_interrupted_or_failed_says_so_in_its_manifest_and_its_report(tmp_path):
    import json

    from absynth.report import markup
    from absynth.store import rundir

    other = tmp_path / "other"
    rundir.start(other, "experiment", name="o", seed=0, config_hash="x", config={})
    for error, status in ((KeyboardInterrupt(), "interrupted"), (ValueError("bad"), "failed")):
        run = tmp_path / status
        with pytest.raises(type(error)), rundir.marks_unfinished():
            rundir.start(run, "experiment", name="r", seed=0, config_hash="x", config={})
            raise error
        manifest = json.loads((run / "manifest.json").read_text())
        assert manifest["status"] == status and manifest["error"] == repr(error)
        assert f"This run is {status}" in "".join(markup._unfinished_banner(manifest))
    # a run started before, outside, is not touched; a complete one has no banner
    assert json.loads((other / "manifest.json").read_text())["status"] == "running"
    assert markup._unfinished_banner({"status": "complete"}) == []


def test_the_cli_takes_ctrl_c_over_before_any_heavy_import():
    """Issue 54: a Ctrl-C while ``absynth.cli`` imported numpy (its first 0.1 s) got
    Python's traceback. The module now imports the standard library only, so ``main``
    installs its handler before numpy, JAX or MuJoCo load."""
    code = "import sys, absynth.cli; print(sorted({'numpy', 'jax', 'mujoco'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=cli_env(), check=True).stdout  # fmt: skip
    assert out.strip() == "[]", out

"""A full disk is one line, exit 2, the real path named and the manifest left "failed"
(issue 54, item 5), on a small tmpfs (skipped where one cannot be mounted)."""

import json
import subprocess
import sys

import pytest
from conftest import cli_env


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs: room for a sweep's manifest and config, not for its results."""
    where = tmp_path / "disk"
    where.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], capture_output=True)


@pytest.mark.slow  # a sweep in a subprocess, compiled cold in CI
def test_a_full_disk_is_one_line_naming_the_real_file_and_the_run_failed(small_disk):
    out = small_disk / "run"
    r = subprocess.run(
        [sys.executable, "-m", "absynth", "sweep", "sweeps/quickstart.toml", "--out", str(out),
         "--set", "run.repetitions=40"],
        capture_output=True, text=True, timeout=600, env=cli_env(),
    )  # fmt: skip
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "During handling" not in r.stderr, r.stderr
    last = lines[-1]
    assert last.startswith("absynth sweep: error: ") and "no space left on the device" in last
    assert str(out) in last and ".tmp" not in last, last
    assert not list(out.rglob("*.tmp"))  # no temporary file left behind
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "No space left" in manifest["error"], manifest

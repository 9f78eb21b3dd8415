"""Resume that survives anything a real run meets: another machine, a torn or corrupt
chunk file, a kill while the references run, a second writer.

Each starts from a copy of the uninterrupted tiny sweep (``reference_run``) or a
killed run of it, and must end with its dataset.
"""

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from conftest import TINY_SWEEP, cli_env, sweep_killed_after

from absynth.cli import main
from absynth.store import rundir
from absynth.study.commands import sweep
from absynth.study.config import sweep_file


def _open(path):
    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()


def _unfinished_copy(reference_run, tmp_path, drop_chunks=()):
    """The reference run as a killed run would leave it: some chunk files gone."""
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    for name in ("metrics.nc", "traces.nc", ".lock"):
        (out / name).unlink(missing_ok=True)
    for i in drop_chunks:
        rundir.chunk_path(out, i).unlink()
    return out


def test_the_manifest_records_the_chunk_layout(reference_run):
    layout = json.loads((reference_run / "manifest.json").read_text())["layout"]
    # tiny: 8 references then 32 points, chunk_size 3 on one device
    assert layout["size"] == layout["per_device"] == 3 and len(layout["ranges"]) == 14
    assert (layout["refs"], layout["points"]) == (8, 32) and layout["ranges"][-1] == [39, 40]


def test_resume_on_a_machine_with_other_devices_keeps_the_recorded_layout(reference_run, tmp_path):
    # chunk 1: references only; 2: references and points; 7, 10: points (7 with traces)
    out = _unfinished_copy(reference_run, tmp_path, drop_chunks=(1, 2, 7, 10))
    before = json.loads((out / "manifest.json").read_text())["layout"]
    r = subprocess.run(
        [sys.executable, "-m", "absynth", "sweep", "--resume", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        env=cli_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
    )
    assert r.returncode == 0, r.stderr
    for i in (1, 2, 7, 10):  # each chunk gone from before the last on disk is named
        assert f"{rundir.chunk_path(out, i)}: missing; recomputing it" in r.stderr
    assert "resuming: 10 of 14 chunks on disk, 4 to run" in r.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["layout"] == before  # not re-chunked for 2 devices (6 a chunk)
    assert manifest["resumed"][-1]["devices"] == ["cpu (cpu:0)", "cpu (cpu:1)"]
    for i, (start, stop) in enumerate(before["ranges"]):
        points = max(stop, 8) - max(start, 8)
        assert len(np.load(rundir.chunk_path(out, i))["diverged"]) == points
    # Each device ran the recorded 3 lanes (the second device padding): the program
    # and the arithmetic of the first run, so the very same dataset.
    assert _open(out / "metrics.nc").identical(_open(reference_run / "metrics.nc"))
    assert _open(out / "traces.nc").identical(_open(reference_run / "traces.nc"))


@pytest.mark.parametrize("damage", ["truncated", "bit_flip", "wrong_length"])
def test_a_corrupt_chunk_is_recomputed_never_merged(reference_run, tmp_path, capsys, damage):
    out = _unfinished_copy(reference_run, tmp_path)
    path = rundir.chunk_path(out, 4)
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "bit_flip":  # inside the largest array: only the zip's CRC-32 sees it
        import zipfile

        with zipfile.ZipFile(path) as z:
            info = max(z.infolist(), key=lambda i: i.compress_size)
        off = info.header_offset  # the local header: 30 bytes, then its name and extra
        name, extra = (int.from_bytes(data[off + i : off + i + 2], "little") for i in (26, 28))
        data[off + 30 + name + extra + info.compress_size // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        arrays = rundir.load_npz(path)
        rundir.atomic_write_npz(path, {k: v[:1] if v.ndim else v for k, v in arrays.items()})
    sweep.run(sweep_file.loads(TINY_SWEEP), out, resume=True)
    assert f"{path}: " in capsys.readouterr().err  # named, and recomputed
    assert _open(out / "metrics.nc").identical(_open(reference_run / "metrics.nc"))


def test_kill_9_while_the_references_run_resumes(reference_run, tiny_file, tmp_path):
    out = tmp_path / "killed"
    r = sweep_killed_after(tiny_file, out, "chunk-00001.npz")  # rows 3-5: references
    assert r.returncode == -signal.SIGKILL, r.stderr
    names = sorted(p.name for p in (out / "chunks").iterdir())
    assert names == ["chunk-00000.npz", "chunk-00001.npz"]
    assert main(["sweep", "--resume", str(out)]) == 0
    assert _open(out / "metrics.nc").identical(_open(reference_run / "metrics.nc"))


def test_a_second_writer_is_refused_and_the_run_left_alone(reference_run, tmp_path, capsys):
    out = _unfinished_copy(reference_run, tmp_path, drop_chunks=(0,))
    with rundir.lock(out):  # as a running `absynth sweep` holds it
        listing = sorted(p.name for p in out.rglob("*"))
        with pytest.raises(SystemExit) as e:
            main(["sweep", "--resume", str(out)])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert f"process {os.getpid()}" in err and "is writing this run directory" in err
    assert sorted(p.name for p in out.rglob("*")) == listing
    assert not rundir.chunk_path(out, 0).exists()


def test_chunks_swapped_or_from_another_run_are_recomputed(reference_run, tmp_path, capsys):
    """Two equal-size chunk files swapped by hand pass the CRC and length checks; each
    chunk records its index and the run's config hash, so both are named and redone."""
    out = _unfinished_copy(reference_run, tmp_path)
    a, b = rundir.chunk_path(out, 3), rundir.chunk_path(out, 4)  # points, 3 rows each
    tmp = a.with_suffix(".tmp")
    a.rename(tmp), b.rename(a), tmp.rename(b)
    other = rundir.load_npz(rundir.chunk_path(out, 5))
    other["config_hash"] = np.array("another run")
    rundir.atomic_write_npz(rundir.chunk_path(out, 5), other)
    sweep.run(sweep_file.loads(TINY_SWEEP), out, resume=True)
    err = capsys.readouterr().err
    assert f"{a}: records chunk 4, not this run's chunk 3" in err, err
    assert f"{b}: records chunk 3, not this run's chunk 4" in err, err
    assert "records config hash another run, not this run's config hash" in err
    assert _open(out / "metrics.nc").identical(_open(reference_run / "metrics.nc"))


def test_a_resume_by_other_code_is_refused_unless_allowed_and_then_recorded(
    reference_run, tmp_path, capsys, monkeypatch
):
    """Issue 54 item 4: a resume after a code change mixed two models silently. Every
    chunk and the practice state record the code's fingerprint; a resume by other code
    is refused, or with allow_code_change recorded, and a chunk or practice state
    written by other code is recomputed, named."""
    from absynth.study.config.schema import ConfigError

    out = _unfinished_copy(reference_run, tmp_path, drop_chunks=(6,))
    ours = rundir.code_fingerprint()
    monkeypatch.setattr(rundir, "code_fingerprint", lambda: "0.1.0+changed")
    with pytest.raises(ConfigError, match=r"started by other code \(0\.1\.0\+[0-9a-f]+\) than"):
        sweep.run(sweep_file.loads(TINY_SWEEP), out, resume=True)
    assert not (out / "metrics.nc").exists()
    monkeypatch.undo()
    # A chunk, and the practice state, written by other code: recomputed, named.
    for path in (rundir.chunk_path(out, 2), out / "familiarised.npz"):
        arrays = rundir.load_npz(path)
        arrays["code"] = np.array("0.1.0+elsewhere")
        rundir.atomic_write_npz(path, arrays)
    sweep.run(sweep_file.loads(TINY_SWEEP), out, resume=True)
    err = capsys.readouterr().err
    for path in (rundir.chunk_path(out, 2), out / "familiarised.npz"):
        assert f"{path}: records code 0.1.0+elsewhere, not this run's code {ours}" in err, err
    assert _open(out / "metrics.nc").identical(_open(reference_run / "metrics.nc"))
    # Allowed: resumed, the old code's chunks kept, both fingerprints in the manifest.
    again = _unfinished_copy(reference_run, tmp_path / "again", drop_chunks=(6,))
    monkeypatch.setattr(rundir, "code_fingerprint", lambda: "0.1.0+changed")
    sweep.run(sweep_file.loads(TINY_SWEEP), again, resume=True, allow_code_change=True)
    manifest = json.loads((again / "manifest.json").read_text())
    assert manifest["code_changes"][-1]["from"] == ours
    assert manifest["code_changes"][-1]["to"] == "0.1.0+changed"
    assert "records code" not in capsys.readouterr().err  # the old chunks were taken
    assert rundir.load_npz(rundir.chunk_path(again, 6))["code"] == "0.1.0+changed"

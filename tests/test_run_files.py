"""Corrupt or changed run files are one line naming the file, and nothing is written
(issue 54, item 6): the manifest records each result's sha256 and the report checks it."""

import json
import shutil

from conftest import run_cli

from absynth.store import rundir


def _copy(run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(run, out)
    shutil.rmtree(out / "report", ignore_errors=True)
    return out


def _one_line(err):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_the_manifest_records_each_results_checksum(reference_run, paper_run):
    for run in (reference_run, paper_run):
        manifest = rundir.read_manifest(run)
        assert set(manifest["checksums"]) >= {"metrics.nc"}, manifest.get("checksums")
        assert rundir.verify(run, manifest) == []
    assert {"learning.nc", "identification.json"} <= set(
        rundir.read_manifest(paper_run)["checksums"]
    )


def test_a_result_changed_in_place_is_refused_by_the_report(paper_run, tmp_path, capsys):
    out = _copy(paper_run, tmp_path)
    path = out / "learning.nc"
    data = bytearray(path.read_bytes())
    data[-64:] = bytes(64)  # the same size, other values
    path.write_bytes(bytes(data))
    status, _, err = run_cli(capsys, "report", str(out), "--no-render")
    line = _one_line(err)
    assert status == 2 and f"{path}: changed since the run wrote it" in line, line
    assert not (out / "report").exists()


def test_an_invalid_manifest_or_identification_is_one_line(
    reference_run, paper_run, tmp_path, capsys
):
    sweep_dir = _copy(reference_run, tmp_path / "a")
    (sweep_dir / "manifest.json").write_text("{ not json")
    for args in (["report", str(sweep_dir), "--no-render"], ["sweep", "--resume", str(sweep_dir)]):
        status, _, err = run_cli(capsys, *args)
        line = _one_line(err)
        assert status == 2 and f"{sweep_dir / 'manifest.json'}: not valid JSON" in line, line
    paper_dir = _copy(paper_run, tmp_path / "b")
    (paper_dir / "identification.json").write_text("[1, 2")
    manifest = rundir.read_manifest(paper_dir)
    manifest["checksums"].pop("identification.json")  # edited by hand, checksum and all
    (paper_dir / "manifest.json").write_text(json.dumps(manifest))
    status, _, err = run_cli(capsys, "report", str(paper_dir), "--no-render")
    line = _one_line(err)
    assert status == 2 and f"{paper_dir / 'identification.json'}: not valid JSON" in line, line
    assert not (paper_dir / "report").exists()

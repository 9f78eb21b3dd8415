"""Reports: every figure type drawn from synthetic and real runs, and a page that links them."""

import csv
import json
import re

import numpy as np
import pytest
import xarray as xr

from absynth.report import filmstrip, page, sweep_figures
from absynth.sim.metrics import METRIC_NAMES, METRICS
from absynth.study.commands import tune_eval

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def synthetic_sweep(path):
    rng = np.random.default_rng(0)
    dims = {"k": 3, "eps": 2, "C": 2, "target": 4, "rep": 3}
    shape = tuple(dims.values())
    ds = xr.Dataset(
        coords={
            "k": ("k", [0.0, 0.5, 1.0]),
            "eps": ("eps", [0.0, 0.8]),
            "C": ("C", [0, 1]),
            "C_value": (("C", "C_row", "joint"), np.array([[[0, 0.75, 0, 1]], [[0, 1, 0, 3]]])),
            "target": ("target", np.arange(4)),
            "rep": ("rep", np.arange(3)),
            "target_x": ("target", [0.1, 0.0, 0.05, 0.12]),
            "target_y": ("target", [0.3, 0.2, 0.1, 0.25]),
            "target_z": ("target", [-0.2, -0.1, -0.15, -0.05]),
        }
    )
    for name in METRIC_NAMES:
        if METRICS[name].unit == "bool":
            values = np.zeros(shape, bool)
            values[2, 1, 1, 0, 0] = name == "diverged"
        elif name == "diverged_step":
            values = np.full(shape, -1, np.int32)
        else:
            values = rng.uniform(0.01, 1.0, shape).astype(np.float32)
            if name in ("mean_power", "energy"):
                values = -values
        ds[name] = (tuple(dims), values, {"units": METRICS[name].unit})
    ds["mean_power"][2, 1, 1, 0, 0] = np.nan
    path.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path / "metrics.nc", engine="scipy")
    (path / "manifest.json").write_text(
        json.dumps({"kind": "sweep", "name": "synthetic", "status": "complete"})
    )
    return ds


def synthetic_traces(path, points=6, samples=120):
    rng = np.random.default_rng(1)
    t = np.arange(samples) * 0.01
    shape3 = (points, samples, 3)
    base = np.cumsum(rng.normal(size=(points, samples, 4)), axis=1) * 0.01
    ds = xr.Dataset(
        coords={
            "point": np.arange(points),
            "time": t,
            "condition": ("point", np.array(["mode 1", "mode 2", "mode 3"] * 2)),
        }
    )
    for name in ("q", "qdot", "qdot_est", "tau_c", "tau_m", "tau_h", "arm_q", "arm_qdot"):
        ds[name] = (("point", "time", "joint"), base + rng.normal(scale=0.01, size=base.shape))
    for name in ("hand_vel", "wrist", "plan", "cuff_force_upper", "cuff_force_wrist", "hand"):
        ds[name] = (("point", "time", "xyz"), np.cumsum(rng.normal(size=shape3), axis=1) * 0.01)
    ds["power"] = (("point", "time"), -np.abs(rng.normal(size=(points, samples))))
    ds["reach_window"] = ("point", np.full(points, 1.0))
    ds.to_netcdf(path / "traces.nc", engine="scipy")
    return ds


def synthetic_tune(path, steps=12):
    rows = []
    for s in range(steps):
        rows.append(
            {
                "step": s,
                "loss": 10 / (s + 1),
                "hand_path": 0.1 * s,
                "energy": 0.01,
                "constraint": 10 / (s + 1),
                "coordination": 0.0,
                "controller.k": 0.1 * s,
                "controller.eps": 0.05 * s,
                "grad_norm": 1.0,
                "lr": 0.1,
                "accepted": int(s != 5),
                "time_s": 0.1,
                "diverged": 0,
            }
        )
    with open(path / "tune_log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (path / "config.toml").write_text("[tune]\n[tune.loss]\nconstraint = 100.0\n")


def _check_page(run_dir, index):
    text = index.read_text()
    pngs = sorted(p.name for p in (run_dir / "report").glob("*.png"))
    assert pngs
    for name in pngs:
        data = (run_dir / "report" / name).read_bytes()
        assert data[:8] == PNG_SIGNATURE, name
        assert 5_000 < len(data) < 3_000_000, (name, len(data))
        assert f"src='{name}'" in text, f"{name} not on the page"
    for svg in (run_dir / "report").glob("*.svg"):
        assert svg.read_text().lstrip().startswith("<?xml") and f"href='{svg.name}'" in text
    linked = set(re.findall(r"src='([^']+)'", text))
    assert linked == set(pngs), "the page links a figure that does not exist"
    return text, pngs


def test_synthetic_sweep_traces_and_tune_report(tmp_path, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    run = tmp_path / "run"
    synthetic_sweep(run)
    synthetic_traces(run)
    synthetic_tune(run)
    tune_eval.write_landscape(run, run)  # as `absynth report DIR --landscape SWEEP_DIR` does
    html_text, pngs = _check_page(run, page.write(run))
    floats = [m for m in METRIC_NAMES if METRICS[m].unit not in ("bool", "step")]
    for metric in floats:
        assert f"map_{metric}.png" in pngs
    for name in (
        "tradeoff.png",
        "workspace_hand_path_dev_rms.png",
        "spread_mean_power.png",
        "diverged.png",
        "coordination_0.png",
        "coordination_2.png",
        "forces_and_power.png",
        "wrist_speed.png",
        "wrist_paths.png",
        "tune_curves.png",
        "tune_trajectory.png",
    ):
        assert name in pngs, name
    assert "no filmstrip: MuJoCo has no offscreen renderer" in html_text
    assert "over the loss evaluated from the metrics of the sweep" in html_text
    assert "<th>metric</th>" in html_text and "hand_path_dev_rms" in html_text


def test_pareto_front_is_the_set_of_non_dominated_points():
    pts = np.array([[1, 1, 1], [2, 2, 2], [0, 3, 1], [1, 1, 0.5], [np.nan, 0, 0]])
    np.testing.assert_array_equal(sweep_figures.pareto_mask(pts), [False, False, True, True, False])


def test_real_sweep_report(reference_run):
    html_text, pngs = _check_page(reference_run, page.write(reference_run, render=False))
    assert "map_constraint_residual.png" in pngs and "coordination_0.png" in pngs
    assert "k=1 eps=0" in html_text  # conditions are labelled by their coordinates


def _gl_library():
    import ctypes.util

    return ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")


@pytest.mark.skipif(
    not _gl_library(),
    reason="no libEGL or libOSMesa: MuJoCo cannot render "
    "offscreen here (the report says so; see the synthetic test)",
)
def test_filmstrip_is_rendered_where_mujoco_can_render(reference_run, tmp_path):
    import os
    import shutil
    import subprocess
    import sys

    run = tmp_path / "copy"
    shutil.copytree(reference_run, run)
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    r = subprocess.run(
        [sys.executable, "-m", "absynth", "report", str(run)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    html_text, pngs = _check_page(run, run / "report" / "index.html")
    assert "filmstrip.png" in pngs, html_text


def test_projection_puts_the_look_at_point_in_the_middle():
    class Cam:
        pos = np.array([0.0, -1.0, 0.0])
        forward = np.array([0.0, 1.0, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        frustum_near, frustum_center, frustum_width = 0.1, 0.0, 0.0
        frustum_bottom, frustum_top = -0.05, 0.05

    u, v = filmstrip.project(Cam, [0.0, 0.0, 0.0], 320, 240)
    assert (u, v) == pytest.approx((160.0, 120.0))
    u, v = filmstrip.project(Cam, [0.1, 0.0, 0.1], 320, 240)
    assert u > 160 and v < 120  # right is forward x up = +x; rows count downwards

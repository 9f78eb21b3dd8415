"""Reports: every figure type drawn from synthetic and real runs, and a page that links them."""

import csv
import json
import re

import numpy as np
import pytest
import xarray as xr

from absynth.report import filmstrip, page, summary, sweep_figures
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
    videos = {v for v in linked if v.endswith(".mp4")}
    assert all((run_dir / "report" / v).is_file() for v in videos), videos
    assert linked - videos == set(pngs), "the page links a figure that does not exist"
    return text, pngs


@pytest.mark.quick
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
        "hand_speed.png",
        "hand_paths.png",
        "tune_curves.png",
        "tune_trajectory.png",
    ):
        assert name in pngs, name
    assert "MuJoCo has no offscreen renderer" in html_text
    assert "over the loss evaluated from the metrics of the sweep" in html_text
    assert "<th>metric</th>" in html_text and "hand_path_dev_rms" in html_text


@pytest.mark.quick
def test_pareto_front_is_the_set_of_non_dominated_points():
    pts = np.array([[1, 1, 1], [2, 2, 2], [0, 3, 1], [1, 1, 0.5], [np.nan, 0, 0]])
    np.testing.assert_array_equal(sweep_figures.pareto_mask(pts), [False, False, True, True, False])


@pytest.mark.quick
def test_real_sweep_report(reference_run):
    """Also issue 56: each caption starts with the figure's number, and a metric of one
    value over every point (all-zero flags were drawn as two-colour maps) is named in one
    line instead of drawn."""
    import re

    html_text, pngs = _check_page(reference_run, page.write(reference_run, render=False))
    assert "map_constraint_residual.png" in pngs and "coordination_0.png" in pngs
    assert "k=1 eps=0" in html_text  # conditions are labelled by their coordinates
    numbers = [int(n) for n in re.findall(r"<strong>Figure (\d+)\.</strong>", html_text)]
    assert numbers and numbers == list(range(1, len(numbers) + 1))
    assert html_text.count("<figure>") == len(numbers)
    note = re.search(r"Not drawn, as they take one value over every point: ([^<]*)\.", html_text)
    assert note and "unstable (0)" in note.group(1), note
    assert "map_unstable.png" not in pngs and "line_unstable.png" not in pngs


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
    # the video of the whole reach, with the filmstrip as its still
    import imageio.v2 as imageio

    video = run / "report" / "reach.mp4"
    with imageio.get_reader(video) as reader:
        meta, frames = reader.get_meta_data(), reader.count_frames()
    assert meta["fps"] == filmstrip.VIDEO_FPS and frames >= 10, (meta, frames)
    assert "<video" in html_text and "poster='filmstrip.png'" in html_text


@pytest.mark.quick
def test_the_film_shows_the_imposed_non_natural_field():
    """The filmstrip and the video show mode 3's first pointing where there is one."""
    conditions = ["mode 1: transparent", "mode 1: transparent", "mode 3: C = [0 1 0 3]", "x"]
    tr = xr.Dataset(coords={"condition": ("point", conditions)})
    assert filmstrip.shown_point(tr) == 2


@pytest.mark.quick
def test_no_summary_or_trade_off_pools_couplings_or_blocks(tmp_path):
    """A residual is of its own C and a block's trials are not another's: the summary
    keeps each C (and each block) apart, the trade-off draws one panel per C with its own
    Pareto front, and a protocol sweep's maps are of one block."""
    ds = synthetic_sweep(tmp_path / "s")
    by, groups = summary.summary_groups(ds)
    assert by == "C" and list(groups) == ["C=0 0.75 0 1", "C=0 1 0 3"]
    fig = sweep_figures.tradeoff(ds)
    panels = [ax for ax in fig.axes if ax.get_title().startswith("C=")]
    assert [ax.get_title() for ax in panels] == list(groups)
    # per C, the panel's points are that C's settings only (k x eps = 6 of them)
    assert all(len(ax.collections[0].get_offsets()) == 6 for ax in panels)
    blocks = np.array(["baseline"] * 2 + ["exposure"] * 3 + ["washout"] * 2)
    trials = ds.expand_dims(trial=len(blocks), axis=-1).assign_coords(block=("trial", blocks))
    trials["mean_power"] = trials["mean_power"].where(trials["block"] == "exposure", 0.0)
    only, name = summary.field_block(trials)
    assert name == "exposure" and only.sizes["trial"] == 3
    by, groups = summary.summary_groups(trials)
    assert by == "C x block" and len(groups) == 6 and "C=0 1 0 3, washout block" in groups


@pytest.mark.quick
def test_a_condition_has_one_colour_in_every_figure():
    """The seed's figures label a condition "mode 4: ..." and the learning curves "mode 4",
    in a different order with a wash-out between: the colour is the condition's."""
    from absynth.report import style

    traces = style.condition_colours(["mode 1: transparent", "mode 3: C = [0 1 0 3]", "mode 4: x"])
    learning = style.condition_colours(["mode 1", "mode 2", "mode 3", "wash-out", "mode 4"])
    assert (
        traces["mode 4: x"] == learning["mode 4"]
        and traces["mode 1: transparent"] == (learning["mode 1"])
    )
    assert len(set(map(str, learning.values()))) == len(learning)  # distinct within a figure
    others = style.condition_colours(["alpha", "beta", "mode 3"])
    assert others["alpha"] != others["mode 3"] != others["beta"]


@pytest.mark.quick
def test_the_interactive_view_is_one_offline_file_with_every_setting(tmp_path):
    """explore.html holds the Vega libraries and the data itself (no script from the
    network), one row per setting of the sweep's axes (k x eps x C here)."""
    from absynth.report import explore

    ds = synthetic_sweep(tmp_path / "s")
    rows, dims, group = explore.settings_table(ds)
    assert dims == ["k", "eps", "C"] and group == "C" and len(rows) == 3 * 2 * 2
    k0 = [r for r in rows if r["k"] == 0.5 and r["eps"] == 0.8 and r["C"] == "C=0 1 0 3"][0]
    want = float(ds["hand_path_dev_rms"].isel(k=1, eps=1, C=1).mean()) * 1e3
    assert k0["hand_deviation_mm"] == pytest.approx(want, rel=1e-6)
    path = tmp_path / "explore.html"
    assert explore.write(ds, path, "synthetic")
    text = path.read_text()
    assert "<script src=" not in text and "vegaEmbed" in text  # inlined, nothing fetched


def test_a_coordination_map_draws_the_coupling_its_block_imposes(tmp_path):
    """Mode 3's C = [0 1 0 3] couples q2 and q4: its line qdot4 = -qdot2 / 3 is drawn on
    that pair's panel and on no other."""
    from absynth.report import paper_figures

    (tmp_path / "t").mkdir()
    tr = synthetic_traces(tmp_path / "t")
    condition = tr["condition"].values[0]
    fig = paper_figures.coordination_maps(tr, condition, C=[[0.0, 1.0, 0.0, 3.0]])
    drawn = {
        ax.get_xlabel() + " " + ax.get_ylabel(): line
        for ax in fig.axes
        for line in ax.get_lines()
        if str(line.get_label()).startswith("C qdot = 0")
    }
    assert list(drawn) == ["qdot2 [rad/s] qdot4 [rad/s]"]
    x, y = drawn["qdot2 [rad/s] qdot4 [rad/s]"].get_data()
    assert np.allclose(y, -np.asarray(x) / 3.0)


@pytest.mark.quick
def test_the_learning_curves_mark_each_block_by_more_than_colour():
    """The wash-out reads in grey print: its trials are shaded, every block has its own
    marker and its name over it, and no two blocks share a marker."""
    import matplotlib.pyplot as plt

    from absynth.report import paper_figures

    blocks = ["mode 1"] * 3 + ["mode 3"] * 3 + ["wash-out"] * 2 + ["mode 4"] * 3
    n = len(blocks)
    keys = ("coordination_shift", "residual_imposed", "learnt", "cuff_force")
    keys += ("hand_path_dev_rms", "movement_time")
    ds = xr.Dataset(
        {key: ("trial", np.linspace(0.0, 1.0, n)) for key in keys},
        coords={
            "trial": np.arange(n),
            "block": ("trial", blocks),
            "recorded": ("trial", np.arange(n) % 3 != 0),
        },  # fmt: skip
    )
    fig = paper_figures.learning_curves(ds)
    try:
        for ax in fig.axes:
            spans = [p.get_path().vertices @ p.get_patch_transform().get_matrix()[:2, :2].T
                     + p.get_patch_transform().get_matrix()[:2, 2] for p in ax.patches]  # fmt: skip
            xs = sorted({(round(v[:, 0].min(), 6), round(v[:, 0].max(), 6)) for v in spans})
            assert (5.5, 7.5) in xs, f"the wash-out (trials 6-7) is not shaded: {xs}"
            markers = {ln.get_label(): ln.get_marker() for ln in ax.lines if ln.get_marker()
                       not in ("None", None, "")}  # fmt: skip
            named = {str(m) for m in markers.values()}
            assert len(named) >= 4, markers  # one marker per block
        names = {t.get_text() for t in fig.axes[0].texts}
        assert set(blocks) <= names, names
    finally:
        plt.close(fig)


@pytest.mark.quick
def test_the_tornado_puts_the_largest_effect_on_top_and_colours_its_sign():
    """sensitivity_figures on a dataset whose relative effects are known: k +1, eps -0.125,
    height +0.025 (J p / y); Sobol' bars with their intervals, two per parameter."""
    import matplotlib.pyplot as plt

    from absynth.report import sensitivity_figures
    from absynth.study.commands import sensitivity

    chosen = [
        ("controller.k", "controller", "k", (), "N m s/rad", 2.0),
        ("controller.eps", "controller", "eps", (), "-", 1.0),
        ("subject.height", "subject", "height", (), "m", 1.0),
    ]
    J, y, x0 = np.array([[2.0, -0.5, 0.1]]), np.array([4.0]), np.array([2.0, 1.0, 1.0])
    ds = sensitivity.dataset(J, y, x0, chosen, ("mean_power",), {})
    fig = sensitivity_figures.tornado(ds)
    ax = fig.axes[0]
    names = [t.get_text() for t in ax.get_yticklabels()]
    assert names == ["subject.height", "controller.eps", "controller.k"]  # largest on top
    widths = [p.get_width() for p in ax.patches]
    np.testing.assert_allclose(widths, [0.025, -0.125, 1.0])
    for p, w in zip(ax.patches, widths, strict=True):  # red where y rises with p, else blue
        r, _, b, _ = p.get_facecolor()
        assert (r > b) == (w > 0), (p.get_facecolor(), w)
    plt.close(fig)
    out, par = ["mean_power", "cuff_force"], ["subject.height", "subject.mass"]
    sobol = xr.Dataset(
        {
            name: (("output", "parameter"), np.full((2, 2), v))
            for name, v in (("S1", 0.3), ("ST", 0.5), ("S1_conf", 0.05), ("ST_conf", 0.1))
        },
        coords={"output": out, "parameter": par},
        attrs={"method": "sobol", "samples": 64},
    )
    fig = sensitivity_figures.global_indices(sobol)
    assert len(fig.axes) == 2 and len(fig.axes[0].patches) == 4  # S1 and ST per parameter
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["height", "mass"]
    assert "Sobol" in fig._suptitle.get_text() and "64 samples" in fig._suptitle.get_text()
    plt.close(fig)


@pytest.mark.quick
def test_every_verdict_a_claim_can_have_is_coloured_on_the_page():
    from absynth.report import markup
    from absynth.study.analysis import claims

    verdicts = {
        claims.REPRODUCED, claims.DIFFERS, claims.UNTESTABLE, claims.HOLDS, claims.FAILS,
        claims.CALIBRATED, claims.MISSES, claims.BY_CONSTRUCTION, claims.VIOLATED,
        claims.NO_POWER,
    }  # fmt: skip
    assert verdicts == set(markup.VERDICT_CLASS)


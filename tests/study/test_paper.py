"""The seed's protocol in silico: the run's structure, and verdicts that follow the numbers."""

import json

import numpy as np
import pytest
import xarray as xr

from absynth.study import claims, paper
from absynth.study.config import ConfigError


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "run"
    paper.run("healthy", out, ["run.repetitions=3", "sim.duration=1.5"])
    return out


def _open(path):
    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()


def test_the_run_directory_holds_the_protocol(paper_run):
    ds = _open(paper_run / "metrics.nc")
    assert list(ds["mode"].values) == ["mode 1", "mode 2", "mode 2b", "mode 3", "mode 4"]
    assert ds.sizes["rep"] == 3
    np.testing.assert_allclose(ds["k"], [0.0, 1.0, 1.0, 1.0, 0.4])
    np.testing.assert_allclose(ds["C_value"].sel(mode="mode 3")[0], [0, 1, 0, 3])
    assert float(abs(ds["mean_power"].sel(mode="mode 1")).max()) == 0.0
    tr = _open(paper_run / "traces.nc")
    assert tr.sizes["point"] == 15 and tr.sizes["time"] == 150
    assert set(tr["condition"].values) == {
        f"{m}: {d}" for m, d in zip(ds["mode"].values, ds["mode_description"].values, strict=True)
    }
    ident = json.loads((paper_run / "identification.json").read_text())
    assert len(ident["pairwise_mode_1"]) == 6
    assert ds["C_value"].sel(mode="mode 2").values[0].tolist() == ident["most_linear_pair"]["C"]
    manifest = json.loads((paper_run / "manifest.json").read_text())
    assert manifest["status"] == "complete" and len(manifest["verdicts"]) == 9
    text = (paper_run / "claims.md").read_text()
    assert text.count("| **reproduced** |") + text.count("| **not reproduced** |") == 9


def _inputs():
    """Protocol numbers under which every claim holds."""
    rng = np.random.default_rng(0)
    base = {
        "cuff_force_upper": np.full(8, 2.0),
        "cuff_force_wrist": np.full(8, 2.0),
        "mean_power": np.full(8, -0.01),
        "energy": np.full(8, -0.01),
        "peak_hand_speed": np.full(8, 0.7),
        "hand_path_dev_rms": np.full(8, 0.002),
        "constraint_residual": np.full(8, 0.1),
    }
    values = {
        m: {k: v.copy() for k, v in base.items()}
        for m in ("mode 1", "mode 2", "mode 2b", "mode 3", "mode 4")
    }
    values["mode 1"]["mean_power"][:] = 0.0
    values["mode 3"]["mean_power"][:] = -0.1 - 0.01 * rng.random(8)
    values["mode 4"]["mean_power"][:] = -0.01
    values["mode 3"]["cuff_force_wrist"][:] = 3.0 + rng.random(8)
    cov = np.array(
        [
            [1.0, 0.2, 0.1, -0.3],
            [0.2, 1.0, 0.3, -0.7],
            [0.1, 0.3, 1.0, -0.2],
            [-0.3, -0.7, -0.2, 1.0],
        ]
    )
    tighter = cov.copy()
    tighter[1, 3] = tighter[3, 1] = -0.8
    covs = {m: cov for m in values} | {"mode 2": tighter}
    per = {m: np.stack([cov] * 8) for m in values}
    per["mode 2"] = np.stack([tighter + 0.001 * i * np.eye(4) for i in range(8)])
    best = {"pair": (2, 4), "C": [0, 0.7, 0, 1]}
    protocol = paper.modes([best["C"]], [[0, 0.5, 0, 1]], "healthy")
    return protocol, values, covs, per, best


def _verdicts(protocol, values, covs, per, best):
    return {
        c["claim"][:40]: c["verdict"]
        for c in claims.claims(protocol, values, covs, per, best, "healthy")
    }


def test_every_verdict_follows_the_numbers():
    protocol, values, covs, per, best = _inputs()
    base = _verdicts(protocol, values, covs, per, best)
    assert set(base.values()) == {"reproduced"}, base

    def flipped(mutate):
        p, v, c, pp, b = _inputs()
        mutate(v, c, pp)
        now = _verdicts(p, v, c, pp, b)
        return [k for k in now if now[k] != base[k]]

    def no_reduction(v, c, pp):
        v["mode 4"]["mean_power"][:] = v["mode 3"]["mean_power"]

    def mode1_power(v, c, pp):
        v["mode 1"]["mean_power"][0] = -1e-6

    def slower_hand(v, c, pp):
        v["mode 3"]["peak_hand_speed"][:] = 0.5

    def moved_path(v, c, pp):
        v["mode 3"]["hand_path_dev_rms"][:] = 0.02

    def same_forces(v, c, pp):
        v["mode 3"]["cuff_force_wrist"][:] = 2.0

    for mutate, expected in (
        (no_reduction, "eps = 0.8 clearly reduces"),
        (mode1_power, "the controller's power is null"),
        (slower_hand, "the hand (wrist) speed"),
        (moved_path, "the hand (wrist) path"),
        (same_forces, "the exo applies larger"),
    ):
        changed = flipped(mutate)
        assert len(changed) == 1 and changed[0].startswith(expected[:20]), (
            mutate.__name__,
            changed,
        )


def test_protocol_refuses_controller_overrides_and_axes():
    with pytest.raises(ConfigError, match="the protocol's modes set the controller"):
        paper.protocol_spec("healthy", ["controller.k=2"])
    with pytest.raises(ConfigError, match="not axes"):
        paper.protocol_spec("healthy", ["subject.height=[1.6, 1.8]"])

"""docs/assumptions.md: every value the model assumes, its plausible range and provenance,
what it decides, and which verdicts of the shipped experiments survive the ranges.

The table of ``absynth assumptions`` (``absynth/study/commands/assumptions.py``), with
what the pages of docs/ have measured each to decide, and (given the run directories of
``absynth paper --models N`` and ``absynth experiment FILE --models N``) each verdict's
robustness over the plausible models and the assumptions that decide it.

    python docs/assumptions.py                          # runs --models 8 of both here
    python docs/assumptions.py --runs DIR [DIR ...]     # reads runs made elsewhere (a GPU)
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import docpage
import numpy as np
import xarray as xr

from absynth.study.commands import assumptions

# What a page of docs/ has measured a value to decide (name -> the page's finding).
DECIDES = {
    "subject.use_dependent_rate": "the drift of the coordination in a transparent exo "
    "(docs/own_coordination.md) and the sign of the later use-dependent after-effect "
    "(docs/exposure_washout.md, experiments/diedrichsen_release.toml)",
    "plant.dry_friction": "the bias the habit adopts in a transparent exo "
    "(docs/own_coordination.md)",
    "subject.co_contraction": "how much mode 3 imposes (docs/co_contraction.md)",
    "subject.null_acceptance_time": "a little of the drift (docs/own_coordination.md)",
}
RUNS = (
    ("paper", ["paper"]),
    ("diedrichsen_release", ["experiment", "experiments/diedrichsen_release.toml"]),
)
MODELS_HERE = 8  # what a CPU draws in a few minutes; the GPU runs 64 and more


def _open(path):
    with xr.open_dataset(path) as ds:
        return ds.load()


def _runs(args) -> list:
    if args.runs:
        return [Path(r) for r in args.runs]
    tmp = Path(tempfile.mkdtemp(prefix="assumptions-"))
    out = []
    for name, command in RUNS:
        run = tmp / name
        docpage.absynth_command(*command, "--models", MODELS_HERE, "--no-report", "--out", run)
        out.append(run)
    return out


def _robustness(runs) -> tuple:
    """Per run: its heading lines and table rows; and per assumption the verdicts it
    decides."""
    lines, decided = [], {}
    for run in runs:
        ds = _open(run / "models.nc")
        manifest = json.loads((run / "manifest.json").read_text())
        device = ", ".join(manifest.get("devices", [])) or "?"
        n = int(ds["drawn"].sum())
        counted = [i for i, k in enumerate(ds["kind"].values) if k in ("test", "prediction")]
        robust = [i for i in counted if bool(ds["robust"][i])]
        lines += [
            "",
            f"### {manifest.get('experiment', run.name)}: {len(robust)} of {len(counted)} "
            f"tests and predictions robust over {n} models",
            "",
            f"`{manifest.get('command', '')}` ({ds.attrs['design']} design, seed "
            f"{ds.attrs['models_seed']}, {ds.attrs['subjects_per_model']} subject(s) per "
            f"model) on {device}; "
            f"{manifest.get('timings', {}).get('wall_s', float('nan')):.0f} s.",
            "",
            "| claim | kind | default's verdict | same verdict | decided by (flips at) | "
            "largest first-order indices |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        keys = [str(a) for a in ds["assumption"].values]
        for i in range(ds.sizes["claim"]):
            c = ds.isel(claim=i)
            who = str(c["decided_by"].values)
            flip = float(c["flips_at"].values)
            decides = (
                "robust"
                if bool(c["robust"])
                else (f"{who} ({flip:.3g})" if who else "no one assumption")
            )
            s1 = c["S1"].values
            top = [j for j in np.argsort(-np.nan_to_num(s1, nan=-1))[:3] if np.isfinite(s1[j])]
            names = ", ".join(f"{keys[j]} {s1[j]:.2f}" for j in top) or "-"
            claim = str(c["claim"].values)
            if who:
                decided.setdefault(who, []).append(claim)
            cells = [claim, str(c["kind"].values), str(c["verdict"].values[0]),
                     f"{float(c['same_share']):.0%}", decides, names]  # fmt: skip
            lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    return lines, decided


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", help="run directories of --models runs")
    args = parser.parse_args()
    t0 = time.perf_counter()
    table = assumptions.rows()
    runs = _runs(args)
    verdict_lines, decided = _robustness(runs)
    body = [
        "Every value the model assumes rather than measures, with the range a referee would "
        "accept and its provenance, as `absynth assumptions` lists them (the ranges live "
        "beside the values in absynth/sim: `params.Assumption`). A range with x multiplies "
        "the default. Calibrated values say to which of the seed's results "
        "(`subject.CALIBRATED`); a claim on that result is listed apart, not counted.",
        "",
        "'decides' joins what a page of docs/ measured a value to decide with the verdicts "
        "of the shipped experiments it decides over the plausible models (the runs below: "
        "every subject and plant assumption drawn from its range, `--models`). The "
        "module constants and ABLE's link masses are compiled into the program and not "
        "drawn; no number could yet be found to calibrate any of them (issue 52, item 4).",
        "",
        "| name | default | plausible range | unit | provenance | decides |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in table:
        default, span = assumptions.shown(r)
        found = [DECIDES[r["name"]]] if r["name"] in DECIDES else []
        found += [f"'{c}'" for c in decided.get(r["name"], [])]
        cells = [r["name"], default, span, r["unit"], r["provenance"], "; ".join(found) or "-"]
        body.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    body += ["", "## The shipped experiments' verdicts over plausible models"] + verdict_lines
    docpage.write("assumptions.py", "What the model assumes", body, t0)


if __name__ == "__main__":
    main()

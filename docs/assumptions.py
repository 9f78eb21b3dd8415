"""docs/assumptions.md: every value the model assumes, its plausible range and provenance,
what it decides, and which verdicts of the shipped experiments survive the ranges.

The table of ``absynth assumptions`` (``absynth/study/commands/assumptions.py``), with
what the pages of docs/ have measured each to decide, and (given the run directories of
``absynth paper --models N`` and ``absynth experiment FILE --models N``) each verdict's
robustness over the plausible models and the assumptions that decide it.

    python docs/assumptions.py                          # runs --models 8 of both here
    python docs/assumptions.py --runs docs/data/models/*   # the runs kept (a GPU's)
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import docpage
import xarray as xr

from absynth.study.analysis import robustness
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
    decides. The robustness is recomputed from each run's models.nc by today's
    ``robustness.of_dataset`` (the verdicts and effects are the run's)."""
    lines, decided = [], {}
    for run in runs:
        ds = _open(run / "models.nc")
        manifest = json.loads((run / "manifest.json").read_text())
        device = ", ".join(manifest.get("devices", [])) or "?"
        rows = robustness.of_dataset(ds)
        n, kept = int(ds["drawn"].sum()), int(ds["plausible"].values[1:].sum())
        counted = [r for r in rows if r["kind"] in ("test", "prediction")]
        wall = manifest.get("timings", {}).get("wall_s", float("nan"))
        lines += [
            "",
            f"### {manifest.get('experiment', run.name)}: {sum(r['robust'] for r in counted)} "
            f"of {len(counted)} tests and predictions robust over {kept} plausible models",
            "",
            f"`{manifest.get('command', '')}` ({ds.attrs['design']} design, seed "
            f"{ds.attrs['models_seed']}, {ds.attrs['subjects_per_model']} subject(s) per "
            f"model) on {device}, {wall:.0f} s; {n - kept} of the {n} drawn models set "
            "apart as implausible (a pointing of their transparent block unstable, "
            "unfinished or diverged). Run directory kept in "
            f"`docs/data/models/{run.name}/` (models.nc, manifest.json).",
            "",
            "| claim | kind | default's verdict | same verdict | robustness |",
            "| --- | --- | --- | --- | --- |",
        ]
        for r in rows:
            if r["decided_by"]:
                decided.setdefault(r["decided_by"], []).append(r["claim"])
            cells = [r["claim"], r["kind"], r["verdict"], f"{r['same_share']:.0%}",
                     robustness.label_text(r, {})]  # fmt: skip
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
        "drawn. No range has been narrowed by a fit to a published number yet (issue 52, "
        "item 4, is not built): every range is the one beside its value.",
        "",
        "A verdict is robust where at least 90 % of the plausible drawn models give the "
        "default model's verdict. Where fewer do, it is 'decided by' an assumption only if "
        "the best split of the models on one assumption separates them better than the "
        "best split of shuffled verdicts does in 95 % of 200 shuffles (the best of 36 "
        "splits always finds some agreement); otherwise no single assumption decides it "
        "at this number of models.",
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

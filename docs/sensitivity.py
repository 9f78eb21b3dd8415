"""docs/sensitivity.md: what the mode 3 outcomes depend on, locally and globally.

    python docs/sensitivity.py                 # runs both analyses, writes the page
    python docs/sensitivity.py LOCAL GLOBAL    # from runs of absynth sensitivity

``sweeps/sensitivity_mode3.toml``: the seed's mode 3 (C = [0 1 0 3], k = 1, eps = 0)
on the healthy subject at the seed's target, two noise seeds, practised 10 trials.
Local: ``absynth sensitivity CONFIG`` (every continuous parameter's derivative
through the rollout); global: ``--method sobol`` over the config's population.
"""

import sys
import time
from pathlib import Path

import docpage
import numpy as np
import xarray as xr

import absynth

CONFIG = absynth.CHECKOUT / "sweeps" / "sensitivity_mode3.toml"
TOP = 5

INTRO = """\
`sweeps/sensitivity_mode3.toml`: the seed's mode 3 (C = [0 1 0 3], k = 1,
eps = 0) on the healthy subject at the seed's target, two noise seeds, the
subject practised 10 trials in the exo (`run.familiarisation`, the learner's
closed form; no derivative is taken through it).

## Local: gradients at the preset's values

    absynth sensitivity sweeps/sensitivity_mode3.toml

The largest relative effects (dy/y per scale of p: the elasticity, or, for a
parameter that is 0 at the preset, per a tenth of its vector's largest entry or
of its allowed range; `absynth/study/commands/sensitivity.py`). The residual
depends on the synergy and on C only through their ratios, so their rows come
in equal and opposite pairs (`tests/study/test_sensitivity.py` checks this
identity for C to 1e-6).
"""

GLOBAL = """\
## Global: Sobol' indices over the healthy population's ranges

    absynth sensitivity sweeps/sensitivity_mode3.toml --method sobol

The ranges are the population's in the TOML (stature and mass from ANSUR II;
the reflex delay, the hand and synergy reflexes, the motor noise, the slow
learning rate and the intended duration over stated ranges). The hand reflex
stops short of where this model's delayed reflex loop oscillates (above ~1.15
times the preset's stiffness at 55-60 ms): people's do not, so the model's
reflexes are the part to improve before these ranges can widen. Total indices
ST with their 95 % bootstrap half-width, S1 in brackets.
"""


def local_table(ds) -> list:
    lines = ["| outcome (value) | largest relative effects |", "| --- | --- |"]
    for o in ds["output"].values:
        r = ds["relative_effect"].sel(output=o)
        order = np.argsort(-np.abs(np.nan_to_num(r.values)))[:TOP]
        unit = str(ds["output_unit"].sel(output=o).values)
        value = float(ds["value"].sel(output=o))
        effects = ", ".join(
            f"{str(ds['parameter'].values[i]).split('.', 1)[1]} {float(r.values[i]):+.3g}"
            for i in order
        )
        lines.append(f"| {o} ({value:.4g} {unit}) | {effects} |")
    return lines


def global_table(ds) -> list:
    outputs = list(ds["output"].values)
    lines = ["| " + " | ".join(f"{o} | ST" for o in outputs) + " |"]
    lines.append("| " + " | ".join("--- | ---" for _ in outputs) + " |")
    names = [str(p).replace("subject.", "") for p in ds["parameter"].values]
    tops = [np.argsort(-ds["ST"].sel(output=o).values)[:TOP] for o in outputs]
    for row in range(TOP):
        cells = []
        for o, top in zip(outputs, tops, strict=True):
            i = top[row]
            st, half = (float(ds[k].sel(output=o).values[i]) for k in ("ST", "ST_conf"))
            s1 = float(ds["S1"].sel(output=o).values[i])
            cells.append(f"{names[i]} | {st:.2f} +- {half:.2f} ({s1:.2f})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _run(out, *args):
    docpage.absynth_command("sensitivity", CONFIG, "--out", out, *args, "--no-report")
    return out


def main(local=None, sobol=None):
    t0 = time.perf_counter()
    with docpage.scratch() as tmp:
        local = local or _run(Path(tmp) / "local")
        sobol = sobol or _run(Path(tmp) / "sobol", "--method", "sobol")
        with xr.open_dataset(Path(local) / "sensitivity.nc", engine="scipy") as ds:
            body = [INTRO] + local_table(ds.load())
        with xr.open_dataset(Path(sobol) / "sobol.nc", engine="scipy") as ds:
            ds = ds.load()
            body += ["", GLOBAL, f"{ds.attrs.get('samples')} samples.", ""] + global_table(ds)
    docpage.write("sensitivity.py", "What the mode 3 outcomes depend on", body, t0)


if __name__ == "__main__":
    main(*sys.argv[1:3])

"""What every figure of a report shares: matplotlib's settings, labels with units,
condition colours, and how a sweep's dimensions become axes.

Figures are pure functions from datasets to matplotlib figures (one module per kind:
see ``absynth.report``). Every axis carries its unit, every colour bar its name; a
condition keeps its colour in every figure.
"""

import matplotlib.pyplot as plt
import numpy as np

from absynth.sim.metrics import METRICS

# Not axes of a map: targets and seeds pool; a [protocol]'s trials and a population's
# subjects have their own figures.
NON_GRID = ("target", "rep", "trial", "subject")
plt.rcParams.update(
    {
        "figure.dpi": 110,
        "font.size": 9,
        "axes.titlesize": 9,
        "axes.labelsize": 9,
        "legend.fontsize": 8,
    }
)


def label(metric: str) -> str:
    return f"{metric} [{METRICS[metric].unit}]" if metric in METRICS else metric


def condition_colours(conditions):
    cmap = plt.get_cmap("tab10")
    return {c: cmap(i % 10) for i, c in enumerate(dict.fromkeys(conditions))}


def grid_dims(ds):
    """The sweep's own dimensions, numeric-coordinate ones first."""
    dims = [d for d in ds["hand_path_dev_rms"].dims if d not in NON_GRID]
    numeric = [
        d for d in dims if ds[d].dtype.kind in "fi" and ds.sizes[d] > 1 and not is_index_dim(ds, d)
    ]
    return numeric, [d for d in dims if d not in numeric]


def is_index_dim(ds, dim):
    return f"{dim}_value" in ds.coords or dim == "C"


def dim_label(ds, dim, i):
    if f"{dim}_label" in ds.coords:  # a zip group's own names for its settings
        return str(ds[f"{dim}_label"].values[i])
    if dim == "C" and "C_value" in ds.coords:
        rows = np.asarray(ds["C_value"].isel(C=i)).round(3)
        return "C=" + ";".join(" ".join(f"{v:g}" for v in r) for r in rows)
    value = ds[dim].values[i]
    return f"{dim}={value:g}" if isinstance(value, (float, np.floating)) else f"{dim}={value}"


def axis_label(dim):
    units = {"k": "k [N m s/rad]", "eps": "eps [-]"}
    return units.get(dim, dim)


def edges(v):
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def short(v):
    return f"{v:g}" if isinstance(v, (float, np.floating)) else str(v)

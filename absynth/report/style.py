"""What every figure of a report shares: matplotlib's settings, labels with units,
condition colours, and how a sweep's dimensions become axes.

Figures are pure functions from datasets to matplotlib figures (one module per kind:
see ``absynth.report``). Every axis carries its unit, every colour bar its name; a
condition keeps its colour in every figure.
"""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from absynth.sim.metrics import METRICS

# Not axes of a map: targets and seeds pool; a [protocol]'s trials and a population's
# subjects have their own figures.
NON_GRID = ("target", "rep", "trial", "subject")
plt.rcParams.update(
    {
        "figure.dpi": 110,
        "svg.fonttype": "none",  # an SVG's text stays text: editable, searchable
        "font.size": 9,
        "axes.titlesize": 9,
        "axes.labelsize": 9,
        "legend.fontsize": 8,
    }
)


def label(metric: str) -> str:
    return f"{metric} [{METRICS[metric].unit}]" if metric in METRICS else metric


# One colour per condition in every figure: the seed's modes and the common blocks by
# name (a trace's condition "mode 3: ..." is mode 3's), the rest in order after them.
FIXED_COLOURS = {
    "mode 1": "tab:blue",
    "baseline": "tab:blue",
    "mode 2": "tab:orange",
    "mode 2b": "tab:green",
    "mode 3": "tab:red",
    "exposure": "tab:red",
    "mode 4": "tab:purple",
    "wash-out": "tab:brown",
    "washout": "tab:brown",
}


def condition_colours(conditions):
    """``{condition: colour}``, the same colour for a condition in every figure."""
    cmap = plt.get_cmap("tab10")
    taken = {matplotlib.colors.to_hex(x) for x in FIXED_COLOURS.values()}
    free = [c for c in (cmap(i) for i in range(10)) if matplotlib.colors.to_hex(c) not in taken]
    spare = iter(free * 8)
    out = {}
    for c in dict.fromkeys(conditions):
        name = str(c).split(":", 1)[0].strip()
        out[c] = FIXED_COLOURS.get(name) or next(spare)
    return out


# ... and one marker, so that a block reads without its colour (printed in grey, or by
# a reader who does not tell red from brown).
FIXED_MARKERS = {
    "mode 1": "o",
    "baseline": "o",
    "mode 2": "s",
    "mode 2b": "D",
    "mode 3": "^",
    "exposure": "^",
    "mode 4": "v",
    "wash-out": "X",
    "washout": "X",
}
WASHOUT = ("wash-out", "washout")


def condition_markers(conditions):
    """``{condition: marker}``, like ``condition_colours``."""
    spare = iter(["P", "*", "h", "<", ">", "p", "d", "8"] * 8)
    out = {}
    for c in dict.fromkeys(conditions):
        name = str(c).split(":", 1)[0].strip()
        out[c] = FIXED_MARKERS.get(name) or next(spare)
    return out


def mark_blocks(axes, trial, blocks, top):
    """A protocol's blocks on every panel by more than colour: a dashed line between two,
    a wash-out shaded grey, and each block's name over its middle on the ``top`` panels."""
    trial, blocks = np.asarray(trial), np.asarray(blocks)
    starts = [i for i in range(len(blocks)) if i == 0 or blocks[i] != blocks[i - 1]]
    ends = starts[1:] + [len(blocks)]
    for ax in np.ravel(axes):
        for i, end in zip(starts, ends, strict=True):
            if i:
                ax.axvline(trial[i] - 0.5, color="0.6", lw=0.8, ls="--")
            if str(blocks[i]) in WASHOUT:
                ax.axvspan(trial[i] - 0.5, trial[end - 1] + 0.5, color="0.9", lw=0, zorder=0)
    for ax in np.ravel(top):
        for i, end in zip(starts, ends, strict=True):
            ax.annotate(
                str(blocks[i]),
                ((trial[i] + trial[end - 1]) / 2, 1.0),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                ha="center",
                va="bottom",
            )
    return starts, ends


def grid_dims(ds):
    """The sweep's own dimensions, numeric-coordinate ones first."""
    dims = [d for d in ds["hand_path_dev_rms"].dims if d not in NON_GRID]
    numeric = [
        d for d in dims if ds[d].dtype.kind in "fi" and ds.sizes[d] > 1 and not is_index_dim(ds, d)
    ]
    return numeric, [d for d in dims if d not in numeric]


def is_index_dim(ds, dim):
    """A dimension whose values are settings, not numbers: C, a zip group, a labelled axis."""
    return f"{dim}_value" in ds.coords or f"{dim}_label" in ds.coords or dim == "C"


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

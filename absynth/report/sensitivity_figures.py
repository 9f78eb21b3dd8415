"""Sensitivity figures: the local derivatives' tornado chart and the global (Sobol',
Morris) indices with their intervals."""

import matplotlib.pyplot as plt
import numpy as np

TORNADO_BARS = 10


def tornado(ds):
    """Per outcome, the parameters of largest |relative effect|, signed bars."""
    outputs = list(ds["output"].values)
    fig, axes = plt.subplots(
        1, len(outputs), figsize=(3.3 * len(outputs), 3.6), constrained_layout=True
    )
    axes = np.atleast_1d(axes)
    for ax, o in zip(axes, outputs, strict=True):
        row = ds["relative_effect"].sel(output=o).values
        order = np.argsort(-np.nan_to_num(np.abs(row)))[:TORNADO_BARS][::-1]
        names = [str(ds["parameter"].values[i]) for i in order]
        colours = ["tab:red" if row[i] > 0 else "tab:blue" for i in order]
        ax.barh(range(len(order)), row[order], color=colours)
        ax.set_yticks(range(len(order)), names, fontsize=7)
        ax.axvline(0, color="k", lw=0.6)
        value = float(ds["value"].sel(output=o))
        ax.set_title(f"{o}\n= {value:.3g} {ds['output_unit'].sel(output=o).item()}", fontsize=8)
        ax.set_xlabel("relative effect [-]")
    fig.suptitle("local sensitivity: dy/y per scale of p (red: y rises with p)")
    return fig


def global_indices(ds):
    """Sobol' S1 and ST (or Morris mu* and sigma) per outcome, with intervals."""
    sobol = ds.attrs.get("method") == "sobol"
    first, second = ("S1", "ST") if sobol else ("mu_star", "sigma")
    outputs = list(ds["output"].values)
    names = [str(p).replace("subject.", "") for p in ds["parameter"].values]
    fig, axes = plt.subplots(
        1, len(outputs), figsize=(3.3 * len(outputs), 3.4), constrained_layout=True, sharey=True
    )
    axes = np.atleast_1d(axes)
    y = np.arange(len(names))
    for ax, o in zip(axes, outputs, strict=True):
        a, b = ds[first].sel(output=o).values, ds[second].sel(output=o).values
        ea = ds[f"{first}_conf"].sel(output=o).values
        eb = ds[f"{second}_conf"].sel(output=o).values if sobol else None
        ax.barh(y - 0.2, a, 0.4, xerr=ea, label=first, color="tab:blue")
        ax.barh(y + 0.2, b, 0.4, xerr=eb, label=second, color="tab:orange")
        ax.set_yticks(y, names, fontsize=7)
        ax.set_title(o, fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{'Sobol' if sobol else 'Morris'} indices over the population's ranges "
        f"({ds.attrs.get('samples')} samples)"
    )
    return fig

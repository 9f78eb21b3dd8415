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


MAX_PANELS = 12
COLUMNS = 4


def verdicts_over_models(ds):
    """``models.nc``: each tested claim's effect in every plausible model against the
    assumption that decides its verdict (or, where it is robust, its largest index),
    the models that give the default's verdict filled, the default model a star."""
    counted = [i for i, k in enumerate(ds["kind"].values) if str(k) in ("test", "prediction")][
        :MAX_PANELS
    ]
    if not counted or ds.sizes["model"] < 3:
        return None
    rows = -(-len(counted) // COLUMNS)
    fig, axes = plt.subplots(
        rows, COLUMNS, figsize=(3.0 * COLUMNS, 2.5 * rows), constrained_layout=True,
        squeeze=False,
    )  # fmt: skip
    drawn = ds["drawn"].values
    keys = [str(a) for a in ds["assumption"].values]
    for ax, c in zip(axes.flat, counted):
        claim = ds.isel(claim=c)
        name = str(claim["decided_by"].values)
        if not name:
            s1 = claim["S1"].values
            name = keys[int(np.nanargmax(s1))] if np.isfinite(s1).any() else keys[0]
        x = ds[name.split(".")[1]].values
        y = claim["effect"].values
        same = claim["default_verdict"].values.astype(bool)
        ax.scatter(x[drawn & same], y[drawn & same], s=14, color="tab:blue",
                   label="the default's verdict")  # fmt: skip
        ax.scatter(x[drawn & ~same], y[drawn & ~same], s=14, facecolors="none",
                   edgecolors="tab:red", label="another verdict")  # fmt: skip
        ax.scatter(x[~drawn], y[~drawn], marker="*", s=90, color="k", label="default model")
        flip = float(claim["flips_at"].values)
        if np.isfinite(flip):
            ax.axvline(flip, color="0.5", lw=0.8, ls="--")
        unit = ds[name.split(".")[1]].attrs.get("units", "")
        ax.set_xlabel(f"{name} [{unit}]", fontsize=7)
        ax.set_ylabel("effect", fontsize=7)
        text = str(claim["claim"].values)
        share = float(claim["same_share"].values)
        ax.set_title(f"{text[:48]}{'...' if len(text) > 48 else ''}\n{share:.0%} same verdict",
                     fontsize=7)  # fmt: skip
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(counted) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=6)
    fig.suptitle(
        f"each verdict over {int(drawn.sum())} plausible models: its effect against the "
        "assumption that decides it (dashed: where it flips)",
        fontsize=9,
    )
    return fig

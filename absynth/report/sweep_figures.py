"""A sweep's figures from its metrics.nc: k x eps maps faceted by C, lines, workspace
maps, the trade-off and its Pareto front, spreads, diverged counts, a protocol's
learning per trial, a population's outcomes per subject."""

import matplotlib.pyplot as plt
import numpy as np

from absynth.report import style


def heatmap(ds, metric):
    """metric over the two leading numeric axes, one panel per value of the next axis."""
    numeric, other = style.grid_dims(ds)
    if len(numeric) < 2:
        return None
    x, y = numeric[0], numeric[1]
    facet = (numeric[2:] + other)[:1]
    panels = range(ds.sizes[facet[0]]) if facet else [None]
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(3.6 * len(panels) + 0.8, 3.2),
        squeeze=False,
        constrained_layout=True,
    )
    data = ds[metric]
    keep = {x, y} | set(facet)
    mean = data.mean([d for d in data.dims if d not in keep], skipna=True)
    vmin, vmax = float(np.nanmin(mean)), float(np.nanmax(mean))
    for ax, p in zip(axes[0], panels, strict=True):
        panel = mean.isel({facet[0]: p}) if facet else mean
        # One equal cell per grid value (sweeps are rarely evenly spaced), labelled by value.
        nx, ny = ds.sizes[x], ds.sizes[y]
        img = ax.pcolormesh(
            np.arange(nx + 1) - 0.5,
            np.arange(ny + 1) - 0.5,
            panel.transpose(y, x).values,
            shading="flat",
            vmin=vmin,
            vmax=vmax,
            cmap="viridis",
        )
        ax.set_xticks(range(nx), [f"{v:g}" for v in ds[x].values])
        ax.set_yticks(range(ny), [f"{v:g}" for v in ds[y].values])
        ax.set_xlabel(style.axis_label(x))
        ax.set_ylabel(style.axis_label(y))
        ax.set_title(style.dim_label(ds, facet[0], p) if facet else metric)
    fig.colorbar(
        img,
        ax=axes[0].tolist(),
        label=style.label(metric),
    )
    return fig


def line(ds, metric):
    """metric along the single numeric axis (mean and spread over the rest)."""
    numeric, _ = style.grid_dims(ds)
    if len(numeric) != 1:
        return None
    x = numeric[0]
    data = ds[metric]
    rest = [d for d in data.dims if d != x]
    fig, ax = plt.subplots(figsize=(4.2, 3.0), constrained_layout=True)
    # The middle 68 % of the rest (never a bar below 0 for a quantity that cannot be)
    mean = data.mean(rest, skipna=True)
    lo, hi = (data.quantile(q, rest, skipna=True) for q in (0.16, 0.84))
    err = np.stack([np.maximum(mean - lo, 0).values, np.maximum(hi - mean, 0).values])
    ax.errorbar(ds[x].values, mean.values, yerr=err, marker="o", capsize=3)
    if f"{x}_label" in ds.coords:  # a zip group's named settings: one tick each, by name
        ax.set_xticks(ds[x].values, [str(v) for v in ds[f"{x}_label"].values], fontsize=7)
    ax.set_xlabel(style.axis_label(x))
    ax.set_ylabel(style.label(metric))
    ax.set_title(f"{metric}: mean, 16-84 %", fontsize=9)
    return fig


def workspace(ds, metric):
    """metric per target in the subject's frame: top (x-y) and side (x-z) views, one row
    per coupling (never pooled), over the settings with the field on (k > 0) where a k
    axis has both."""
    if ds.sizes.get("target", 1) < 2:
        return None
    _, facets = style.grid_dims(ds)
    facet = facets[0] if facets else None
    view, on = ds, ""
    if "k" in ds.dims:
        k = np.asarray(ds["k"].values, float)
        if (k > 0).any() and (k == 0).any():
            view, on = ds.isel(k=np.flatnonzero(k > 0)), ", field on (k > 0)"
    rows = range(view.sizes[facet]) if facet else [None]
    parts = [view if r is None else view.isel({facet: r}) for r in rows]
    means = [p[metric].mean([d for d in p[metric].dims if d != "target"], skipna=True)
             for p in parts]  # fmt: skip
    finite = np.concatenate([np.asarray(m.values, float).ravel() for m in means])
    finite = finite[np.isfinite(finite)]
    norm = plt.Normalize(*(np.nanmin(finite), np.nanmax(finite))) if finite.size else None
    fig, axes = plt.subplots(
        len(parts), 2, figsize=(7.4, 3.2 * len(parts)), constrained_layout=True, squeeze=False
    )
    tx, ty, tz = (ds[f"target_{a}"].values for a in "xyz")
    for row, (data, r) in enumerate(zip(means, rows, strict=True)):
        for ax, (h, v, hl, vl) in zip(
            axes[row],
            (
                (ty, tx, "y, to the left [m]", "x, forward [m]"),
                (ty, tz, "y, to the left [m]", "z, up [m]"),
            ),
            strict=True,
        ):
            sc = ax.scatter(h, v, c=data.values, s=70, cmap="magma", norm=norm, edgecolors="k",
                            linewidths=0.4)  # fmt: skip
            ax.scatter([0], [0], marker="*", s=120, c="tab:blue", label="start point")
            ax.set_xlabel(hl)
            ax.set_ylabel(vl)
            ax.set_aspect("equal", adjustable="datalim")
            ax.invert_xaxis()  # from above (x forward, up the page) and from behind
        which = "" if r is None else style.dim_label(ds, facet, r) + ": "
        axes[row][0].set_title(f"{which}top view (targets from the start point)", fontsize=8)
        axes[row][1].set_title(f"{which}seen from behind the subject", fontsize=8)
    axes[0][0].legend(loc="best")
    fig.colorbar(sc, ax=axes.ravel().tolist(), label=style.label(metric))
    fig.suptitle(f"{metric} per target, mean over the other settings{on}", fontsize=9)
    return fig


def pareto_mask(points):
    """Rows of ``points`` (n, m) not dominated in every column (all minimised)."""
    points = np.asarray(points, float)
    keep = np.isfinite(points).all(axis=1)
    for i in range(len(points)):
        if not keep[i]:
            continue
        others = np.delete(points, i, axis=0)
        dominated = np.all(others <= points[i], axis=1) & np.any(others < points[i], axis=1)
        if dominated.any():
            keep[i] = False
    return keep


def tradeoff(ds):
    """Hand-path deviation against dissipated power, coloured by the residual, one panel
    per coupling (a residual is of its own C: couplings are never pooled), each with its
    Pareto front of the three (all minimised), the front's settings labelled."""
    numeric, facets = style.grid_dims(ds)
    if not numeric and not facets:
        return None
    facet = facets[0] if facets else None
    values = list(ds[facet].values) if facet else [None]
    n_points = int(np.prod([ds.sizes[d] for d in numeric])) if numeric else 1
    if n_points < 2:  # one setting per panel: no trade-off to draw
        return None
    fig, axes = plt.subplots(
        1, len(values), figsize=(4.6 * len(values), 3.9), layout="constrained", squeeze=False
    )
    resid_all = ds["constraint_residual"]
    norm = plt.Normalize(float(resid_all.min()), float(resid_all.max()))
    for j, ax in enumerate(axes[0]):
        part = ds if facet is None else ds.isel({facet: j})
        keep = ["hand_path_dev_rms", "mean_power", "constraint_residual"]
        pooled = part[keep].mean([d for d in part[keep[0]].dims if d not in numeric], skipna=True)
        stacked = pooled.stack(point=numeric) if numeric else pooled.expand_dims(point=[0])
        dev = stacked["hand_path_dev_rms"].values * 1000
        power = -stacked["mean_power"].values
        resid = stacked["constraint_residual"].values
        front = pareto_mask(np.stack([dev, power, resid], axis=1))
        sc = ax.scatter(power, dev, c=resid, cmap="viridis_r", norm=norm, s=28)
        title = "every setting" if facet is None else style.dim_label(ds, facet, j)
        if front.all():  # circles on every point would say nothing
            front = np.zeros_like(front)
            title += "\n(every setting on the front of the three)"
        ax.scatter(power[front], dev[front], facecolors="none", edgecolors="crimson", s=90,
                   linewidths=1.2, label="Pareto front")  # fmt: skip
        labels = {}  # settings that land on the same spot share one label
        for i in np.flatnonzero(front):
            point = stacked["point"].values[i]
            point = point if isinstance(point, tuple) else (point,)
            text = ", ".join(f"{d} {x:g}" for d, x in zip(numeric, point, strict=False))
            labels.setdefault((round(power[i], 9), round(dev[i], 6)), []).append(text)
        for (x, y), texts in labels.items():
            ax.annotate(" | ".join(texts), (x, y), fontsize=6, xytext=(4, 3),
                        textcoords="offset points")  # fmt: skip
        ax.set_xlabel("dissipated power, -mean_power [W]")
        ax.set_title(title)
        ax.margins(0.15)
    axes[0][0].set_ylabel("hand_path_dev_rms [mm]")
    axes[0][0].legend(loc="upper left", fontsize=7)
    fig.colorbar(sc, ax=axes[0].tolist(), label="constraint_residual of its C [-]")
    fig.suptitle("what the coordination costs: each point a setting (mean over targets, seeds)")
    return fig


def distributions(ds, metric):
    """metric's spread over targets and repetitions for each grid point."""
    grid = [d for d in ds[metric].dims if d not in style.NON_GRID]
    pool = [d for d in style.NON_GRID if d in ds.dims and ds.sizes[d] > 1]
    if not pool:
        return None
    data = ds[metric]
    if grid:
        stacked = data.stack(point=grid, sample=pool)
        groups = [
            np.asarray(stacked.isel(point=i).values, float) for i in range(stacked.sizes["point"])
        ]
        names = [  # each setting by name (a coupling as its C, not its index)
            " ".join(style.dim_label(ds, d, i) for d, i in zip(grid, at, strict=True))
            for at in np.ndindex(*[ds.sizes[d] for d in grid])
        ]
    else:
        groups, names = [np.asarray(data.values, float).ravel()], ["all"]
    groups = [g[np.isfinite(g)] for g in groups]
    if len(groups) > 40:  # keep it readable: the 40 widest spreads
        order = np.argsort([-np.ptp(g) if g.size else 0 for g in groups])[:40]
        groups, names = [groups[i] for i in order], [names[i] for i in order]
    fig, ax = plt.subplots(figsize=(max(5.0, 0.28 * len(groups) + 2), 3.4), constrained_layout=True)
    ax.boxplot([g if g.size else [np.nan] for g in groups], showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel(style.label(metric))
    ax.set_title(f"{metric}: one box per setting, over {' x '.join(pool)}")
    return fig


def diverged(ds):
    if not int(ds["diverged"].sum()):
        return None
    dims = list(ds["diverged"].dims)
    grid = [d for d in dims if d not in style.NON_GRID] or dims[:1]
    counts = ds["diverged"].sum([d for d in ds["diverged"].dims if d != grid[0]])
    fig, ax = plt.subplots(figsize=(4.2, 3.0), constrained_layout=True)
    ax.bar([style.short(v) for v in ds[grid[0]].values], counts.values, color="crimson")
    ax.set_xlabel(grid[0])
    ax.set_ylabel("diverged rollouts")
    ax.set_title("diverged rollouts (excluded from every mean)")
    return fig


SWEEP_LEARNING_PANELS = (
    "shift_toward_C",
    "constraint_residual",
    "cuff_force_wrist",
    "hand_path_dev_rms",
    "learnt",
    "movement_time",
)


MAX_CURVES = 8


def sweep_learning(ds):
    """A ``[protocol]`` sweep against trial: one curve per setting (mean over targets, seeds)."""
    if "trial" not in ds.dims:
        return None
    grid = [d for d in ds["hand_path_dev_rms"].dims if d not in style.NON_GRID]
    mean = ds[list(SWEEP_LEARNING_PANELS)].mean([d for d in ("target", "rep") if d in ds.dims])
    settings = list(np.ndindex(*[ds.sizes[d] for d in grid]))
    shown = settings[:MAX_CURVES]
    colours = style.condition_colours(range(len(shown)))
    fig, axes = plt.subplots(2, 3, figsize=(11.0, 5.2), sharex=True, constrained_layout=True)
    trial = ds["trial"].values  # integers: whole-trial ticks
    blocks = ds["block"].values
    starts, ends = style.mark_blocks(axes, trial, blocks, top=axes[0])
    for ax, key in zip(axes.flat, SWEEP_LEARNING_PANELS, strict=True):
        for c, idx in enumerate(shown):
            y = mean[key].isel(dict(zip(grid, idx, strict=True))).values
            name = " ".join(style.dim_label(ds, d, i) for d, i in zip(grid, idx, strict=True))
            for k, (i, end) in enumerate(zip(starts, ends, strict=True)):  # no line across blocks
                ax.plot(trial[i:end], y[i:end], "o-", ms=3, lw=1.0, color=colours[c],
                        label=(name or "all") if k == 0 else None)  # fmt: skip
        unit = ds[key].attrs.get("units", "-")
        ax.set_ylabel(f"{key} [{unit}]")
    for ax in axes[1]:
        ax.set_xlabel("recorded trial")
        ax.xaxis.get_major_locator().set_params(integer=True)
    axes[0, 1].legend(loc="best", fontsize=7)
    more = (
        f" (the first {MAX_CURVES} of {len(settings)} settings)"
        if len(settings) > len(shown)
        else ""
    )
    fig.suptitle(f"the protocol's recorded trials, mean over targets and seeds{more}")
    return fig


SUBJECT_OUTCOMES = (
    ("constraint_residual", "residual of its C [-]"),
    ("cuff_force", "cuff force, upper + wrist [N]"),
    ("abs_power", "|mean power| [W]"),
    ("hand_path_dev_rms", "hand path dev. [mm]"),
    ("movement_time", "movement time [s]"),
)


def subject_distributions(ds):
    """Across-subject distributions of each subject's mean outcome, per mode or setting."""
    if "subject" not in ds.dims:
        return None
    pooled = [d for d in ("target", "rep", "trial") if d in ds.dims]
    means = ds.mean(pooled, skipna=True)
    values = {
        "constraint_residual": means["constraint_residual"],
        "cuff_force": means["cuff_force_upper"] + means["cuff_force_wrist"],
        "abs_power": abs(ds["mean_power"]).mean(pooled, skipna=True),
        "hand_path_dev_rms": means["hand_path_dev_rms"] * 1e3,
        "movement_time": means["movement_time"],
    }
    if "mode" in ds.dims:
        groups = [(str(m), {"mode": i}) for i, m in enumerate(ds["mode"].values)]
    else:
        grid = [d for d in ds["hand_path_dev_rms"].dims if d not in style.NON_GRID]
        combos = list(np.ndindex(*[ds.sizes[d] for d in grid]))[:MAX_CURVES]
        groups = [
            (
                " ".join(style.dim_label(ds, d, i) for d, i in zip(grid, c, strict=True)) or "all",
                dict(zip(grid, c, strict=True)),
            )
            for c in combos
        ]
    fig, axes = plt.subplots(1, 5, figsize=(14.0, 3.4), constrained_layout=True)
    for ax, (key, ylabel) in zip(axes, SUBJECT_OUTCOMES, strict=True):
        data = [values[key].isel(sel).values.ravel() for _, sel in groups]
        data = [d[np.isfinite(d)] for d in data]
        ax.boxplot(data, showfliers=False)
        for i, d in enumerate(data):
            jitter = np.linspace(-0.15, 0.15, len(d)) if len(d) > 1 else np.zeros(len(d))
            ax.plot(i + 1 + jitter, d, "o", ms=2.5, color="tab:blue", alpha=0.6)
        ax.set_xticks(range(1, len(groups) + 1), [g for g, _ in groups], rotation=45, ha="right")
        ax.set_ylabel(ylabel)
    fig.suptitle(
        f"across {ds.sizes['subject']} simulated subjects: each dot one subject's mean over "
        f"its {', '.join(pooled)}"
    )
    return fig

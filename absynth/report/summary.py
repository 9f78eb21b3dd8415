"""What a page summarises of a sweep without pooling what must stay apart: the groups
its summary table keeps (modes, couplings, zip settings, blocks), the block its maps
are of, and per coupling the setting that imposes it most."""

import numpy as np

from absynth.report import style


def field_block(ds):
    """A protocol sweep's maps are of one block, never pooled over blocks: the one where
    the field does most (the largest mean |power|). ``(its trials, its name)``; the
    dataset itself and None without blocks."""
    if "trial" not in ds.dims or "block" not in ds.coords:
        return ds, None
    names = list(dict.fromkeys(ds["block"].values))
    power = {b: float(np.abs(ds["mean_power"].where(ds["block"] == b)).mean()) for b in names}
    best = max(names, key=lambda b: (np.nan_to_num(power[b]), -names.index(b)))
    return ds.isel(trial=np.flatnonzero(ds["block"].values == best)), best


def best_settings(ds) -> list:
    """Per coupling (or setting of the first categorical axis), the numeric setting that
    imposes it most (the lowest mean residual of its own C), with its hand-path cost."""
    numeric, facets = style.grid_dims(ds)
    if not numeric or "constraint_residual" not in ds:
        return []
    facet = facets[0] if facets else None
    out = []
    for j in range(ds.sizes[facet]) if facet else [None]:
        part = ds if facet is None else ds.isel({facet: j})
        keep = ["constraint_residual", "hand_path_dev_rms"]
        mean = part[keep].mean([d for d in part[keep[0]].dims if d not in numeric], skipna=True)
        r = mean["constraint_residual"].values
        if not np.isfinite(r).any():
            continue
        at = np.unravel_index(np.nanargmin(r), r.shape)
        where = ", ".join(f"{d} {ds[d].values[i]:g}" for d, i in zip(numeric, at, strict=True))
        head = f"{style.dim_label(ds, facet, j)}: " if facet else ""
        dev = float(mean["hand_path_dev_rms"].values[at]) * 1e3
        out.append(f"{head}lowest residual {r[at]:.3g} at {where} (hand {dev:.1f} mm)")
    return out


def summary_groups(ds):
    """What the summary keeps apart: ``(what, {label: mask})`` over the paired modes, the
    couplings or a zip group's settings (the first such dimension), and a protocol's
    blocks; ``(None, {})`` for a sweep with none of them."""
    _, facets = style.grid_dims(ds)
    dims = (["mode"] if "mode" in ds.dims else []) + [f for f in facets if f != "mode"][:1]
    blocks = "block" in ds.coords and "trial" in ds.dims
    if not dims and not blocks:
        return None, {}
    like = ds["diverged"]
    def name(d, i):
        value = ds[d].values[i]
        return value if isinstance(value, str) else style.dim_label(ds, d, i)

    options = [[(name(d, i), like[d] == ds[d].values[i]) for i in range(ds.sizes[d])] for d in dims]
    if blocks:
        names = list(dict.fromkeys(ds["block"].values))
        options.append([(f"{b} block", ds["block"] == b) for b in names])
    groups = {"": True}
    for opts in options:
        groups = {
            (f"{g}, {label}" if g else label): mask & m
            for g, mask in groups.items()
            for label, m in opts
        }
    return " x ".join(dims + (["block"] if blocks else [])), groups

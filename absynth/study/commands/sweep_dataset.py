"""A finished sweep as labelled data: the chunks' metrics merged into ``metrics.nc``
(one dimension per axis, ``target``, ``rep``, and ``trial`` with a protocol), the
selected points' traces as ``traces.nc``, and the summary printed at the end."""

import json

import numpy as np

from absynth.sim import metrics
from absynth.store import datasets, rundir
from absynth.study.config import grid, protocol_config


def summary(ds, manifest, run_dir) -> str:
    n = manifest["rollouts"] * manifest.get("trials_per_point", 1)
    t = manifest["timings"]
    recorded = f", {ds.sizes['trial']} recorded trials per point" if "trial" in ds.dims else ""
    lines = [
        f"\n{n} rollouts{recorded} in {t['wall_s']:.1f} s (compile "
        f"{sum(t['compile_s'].values()):.1f} s, run {t['run_s']:.1f} s"
        + (f", {t['rollouts_per_s']:.4g} rollouts/s" if t.get("rollouts_per_s") else "")
        + f"); diverged: {manifest['diverged']} (excluded from the means below)"
    ]
    for flag, advice in (
        (
            "unstable",
            "the field oscillated from step to step: lower controller.k or sim.control_dt",
        ),
        (
            "unfinished",
            "the reach had not stopped when the simulation ended: lengthen "
            "sim.duration (endpoint_error then measures a reach in flight)",
        ),
    ):
        count = int(np.nansum(ds[flag].values)) if flag in ds else 0
        if count:
            lines.append(f"  warning: {count} {flag}: {advice}")
    for name in ("hand_path_dev_rms", "constraint_residual", "mean_power", "cuff_force_wrist"):
        v = ds[name].values
        lines.append(
            f"  {name:<22} mean {np.nanmean(v):.4g} {ds[name].attrs['units']}  "
            f"[{np.nanmin(v):.4g}, {np.nanmax(v):.4g}]"
        )
    lines.append(f"results: {run_dir}/metrics.nc")
    return "\n".join(lines)


def merge(plan, parts, ref_diverged):
    """The metrics of every chunk as one labelled xarray Dataset (``trial`` last with a
    ``[protocol]``)."""
    protocol = plan.spec.protocol
    dims, shape, coords = plan.dims, plan.shape, grid.coordinates(plan)
    if protocol:
        _, recorded, block, in_block = protocol_config.trials(protocol, 1)
        dims, shape = dims + ("trial",), shape + (len(recorded),)
        coords |= {
            "trial": ("trial", np.arange(len(recorded))),
            "block": ("trial", block),
            "trial_in_block": ("trial", in_block),
            "trial_of_protocol": ("trial", recorded),
        }
    names = metrics.METRIC_NAMES + (protocol_config.LEARNING_KEYS if protocol else ())
    data = {k: np.concatenate([p[k] for p in parts]).reshape(shape) for k in names}
    # A diverged rollout (or one whose reference diverged) is data, never an average.
    ref_bad = ref_diverged[plan.ref_index(np.arange(plan.n_points))].reshape(shape)
    excluded = data["diverged"].astype(bool) | ref_bad
    attrs = {
        "title": f"absynth sweep {plan.spec.name}",
        "config_hash": plan.spec.config_hash(),
        "config": json.dumps(plan.spec.effective, sort_keys=True),
        "absynth_version": rundir.versions()["absynth"],
        "note": "float metrics of diverged rollouts are NaN (excluded from aggregates)",
        "law": plan.spec.fixed.get("controller.law", "constraint"),
    }
    if "controller.K_form" in plan.spec.fixed:
        attrs["K_form"] = plan.spec.fixed["controller.K_form"]
    if protocol:
        attrs["protocol"] = (
            f"{protocol['familiarisation']} practice trials (not recorded), then blocks "
            + ", ".join(f"{b['name']} ({b['trials']})" for b in protocol["blocks"])
        )
    ds = datasets.metrics_dataset(dims, coords, data, excluded, attrs)
    ds["reference_diverged"] = (
        dims,
        ref_bad,
        {"description": "the transparent reference of this point diverged (metrics set to NaN)"},
    )
    if protocol:
        for name, what in LEARNING_DESCRIPTIONS.items():
            values = np.where(excluded, np.nan, data[name]).astype(np.float32)
            ds[name] = (dims, values, {"units": "N m", "description": what})
    return ds


LEARNING_DESCRIPTIONS = {
    "learnt": "what the subject expected along its arm's redundant direction at this "
    "trial's start, at peak planned speed (two-rate learner, sim/learning.py)",
    "felt": "the interaction it felt along that direction beyond its internal model, "
    "projected on the planned speed profile (the learner's error is felt - learnt)",
}


def traces_dataset(plan, flat, trace, hand, window, dt, cfg):
    idx = np.unravel_index(flat, plan.shape)
    coords = {}
    all_coords = grid.coordinates(plan)
    for pos, dim in enumerate(plan.dims):
        coords[f"{dim}_index"] = ("point", idx[pos])
        values = all_coords[dim][1]
        if np.ndim(values) == 1 and np.asarray(values).dtype.kind in "fiub":
            coords[f"{dim}"] = ("point", np.asarray(values)[idx[pos]])
    coords["condition"] = ("point", grid.condition_labels(plan, flat))
    return datasets.traces_dataset(
        coords,
        trace,
        hand,
        window,
        {"title": f"absynth traces {plan.spec.name}"},
        time=cfg.sample_times(dt, np.shape(hand)[1]),
        rate_hz=1.0 / (cfg.decimation * dt),
    )

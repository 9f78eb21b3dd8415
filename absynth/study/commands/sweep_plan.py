"""A sweep's plan before it runs: its chunk layout and rows, the traced points, and
what ``--dry-run`` says (the expansion, memory against the device's, a time estimate
from ``benchmarks/results``, whether the program is already compiled)."""

import json
import os
from pathlib import Path

import jax
import numpy as np

from absynth.sim import batch, chain, metrics
from absynth.store import rates
from absynth.study.config import grid, protocol_config
from absynth.study.config.schema import ConfigError
from absynth.study.config.sweep_file import sim_config

TRACE_FLOATS = 53  # floats in one 100 Hz sample of a types.Trace


def per_device_chunk(spec, devices) -> int:
    """Rollouts per device per compiled batch: run.chunk_size, else by platform."""
    return spec.run.get("chunk_size") or (8192 if devices[0].platform == "gpu" else 256)


def chunk_layout(plan, per_device: int, n_devices: int) -> dict:
    """The one pass's chunks: ``{"size", "per_device", "ranges", "refs", "points"}``.

    Rows ``[0, refs)`` are the references, ``[refs, refs + points)`` the points;
    each chunk is ``size`` rows, run as ``per_device`` lanes on every device. A
    resume on another number of devices keeps both: each device runs the same
    lanes as before (padding the rest), so the same compiled arithmetic gives the
    same numbers.
    """
    size, ranges = grid.chunk_ranges(plan.n_refs + plan.n_points, per_device, n_devices)
    return {
        "size": size,
        "per_device": size // n_devices,
        "ranges": [list(r) for r in ranges],
        "refs": plan.n_refs,
        "points": plan.n_points,
    }


def describe(plan, plant, layout) -> str:
    """The expanded plan, for --dry-run."""
    spec = plan.spec
    what = "protocols" if spec.protocol else "rollouts"
    lines = [
        f"sweep {spec.name!r}: {plan.n_points} {what} "
        f"(+ {plan.n_refs} transparent references), dims {dict(zip(plan.dims, plan.shape))}"
    ]
    for a in plan.axes:
        for key in a.keys:
            vals = a.values[key]
            shown = ", ".join(_short(v) for v in vals[:4]) + (", ..." if len(vals) > 4 else "")
            lines.append(f"  axis {a.dim:<18} {key:<28} {len(vals):>4} values: {shown}")
    lines.append(
        f"  axis {'target':<18} {'[targets]':<28} {len(plan.targets):>4} reachable "
        f"targets (offsets from the start point, m)"
    )
    for t, why in plan.dropped:
        lines.append(f"    dropped target {np.round(t, 4).tolist()}: {why}")
    lines.append(f"  axis {'rep':<18} {'run.repetitions':<28} {plan.shape[-1]:>4} noise seeds")
    fixed = ", ".join(f"{k} = {_short(v)}" for k, v in spec.fixed.items()) or "none"
    lines.append(f"  fixed: {fixed}")
    per = estimate_bytes_per_rollout(plant, sim_config(spec), program_of(plan) == "sweep_traced")
    size = layout["size"]
    n_trials, recorded = 1, 1
    if spec.protocol:
        p = spec.protocol
        trials = protocol_config.schedule_of(plan, plant)
        n_trials, recorded = trials.n_trials, trials.n
        blocks = ", ".join(
            f"{b['name']} ({b['trials']}, "
            + ("the point's own field" if b["field"] is None else f"k = {b['field']['k']:g}")
            + ")"
            for b in p["blocks"]
        )
        lines.append(
            f"  protocol: {p['familiarisation']} practice trials, then {blocks}: each point "
            f"is {n_trials} ordered trials of a learning subject; the trial dimension has "
            f"the {recorded} recorded ones"
        )
        per = per + 3 * recorded * (sim_config(spec).steps(plant.dt) // 10) * 3 * 4
    lines.append(
        f"  chunks: {len(layout['ranges'])} of {size} "
        f"{'protocols' if spec.protocol else 'rollouts'} (references first), "
        f"{sim_config(spec).steps(plant.dt) * n_trials} steps each, one compiled program"
    )
    need, have = per * size, device_memory_bytes()
    lines.append(
        f"  device memory per chunk: ~{need / 2**20:.0f} MiB "
        f"(estimate: {per / 1024:.1f} KiB per rollout)"
        + (f" of the device's {have / 2**20:.0f} MiB" if have else "")
    )
    if have and need > have:
        lines.append(
            f"  warning: the chunk needs more than the device has; the run refuses it unless "
            f"--force: lower run.chunk_size (now {size})"
        )
    host, host_have = host_bytes(plan, plant), host_memory_bytes()
    lines.append(
        f"  host memory for the whole run: ~{host / 2**30:.2f} GiB (the references' hand "
        "paths, every point's metrics and traces, the merged dataset)"
        + (f" of the {host_have / 2**30:.1f} GiB available" if host_have else "")
    )
    if host_have and host > host_have:
        lines.append(
            "  warning: the run needs more host memory than is available; it refuses unless "
            "--force: split the sweep (fewer points or repetitions per run)"
        )
    lines.append(time_estimate(plan, plant, layout, n_trials))
    values = plan.n_points * recorded * len(metrics.METRIC_NAMES)
    lines.append(f"  metrics.nc: ~{values * 4 / 2**20:.1f} MiB")
    return "\n".join(lines)


def device_memory_bytes() -> int | None:
    """What the first device can hold: a GPU's allocator limit, else the host's memory."""
    stats = jax.local_devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"])
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def time_estimate(plan, plant, layout, n_trials=1) -> str:
    """The run's time from what this code measured on this kind of device (``rates``:
    any sweep that finished, or ``absynth bench``), or that it has no such measurement."""
    kind = jax.devices()[0].device_kind
    rows = rates.measured(kind)
    if not rows:
        return (
            f"  time: no rate measured on {kind} with this code yet (any sweep that runs "
            "here, or absynth bench, records one)"
        )
    row = min(rows, key=lambda r: (abs(np.log(r["batch"] / max(layout["per_device"], 1))),
                                   -len(r["date"])))  # fmt: skip
    per_rollout = sim_config(plan.spec).physics_steps(plant.dt)
    steps = (plan.n_refs + plan.n_points) * n_trials * per_rollout
    run_s = steps / (row["steps_per_s"] * len(jax.devices()))
    return (
        f"  time: ~{run_s + row['compile_s']:.0f} s ({row['compile_s']:.0f} s compiling, "
        f"{run_s:.0f} s running at {row['steps_per_s']:.3g} steps/s per device, as this code "
        f"measured at batch {row['batch']} on {kind} ({row['source']}, {row['date']}))"
    )


def check_memory(plan, plant, layout, force: bool):
    """Refuse a chunk the device cannot hold, or a run the host cannot (the estimates of
    ``describe``), unless forced."""
    per = estimate_bytes_per_rollout(
        plant, sim_config(plan.spec), program_of(plan) == "sweep_traced"
    )
    need, have = per * layout["size"], device_memory_bytes()
    if have and need > have and not force:
        raise ConfigError(
            f"run.chunk_size: a chunk of {layout['size']} needs ~{need / 2**20:.0f} MiB, more "
            f"than the device's {have / 2**20:.0f} MiB; lower run.chunk_size, or pass --force"
        )
    host, host_have = host_bytes(plan, plant), host_memory_bytes()
    if host_have and host > host_have and not force:
        raise ConfigError(
            f"the sweep: {plan.n_points} points and {plan.n_refs} references need ~"
            f"{host / 2**30:.1f} GiB of host memory for the whole run, more than the "
            f"{host_have / 2**30:.1f} GiB available; split it (fewer points or repetitions "
            "per run), or pass --force"
        )


def host_bytes(plan, plant) -> int:
    """Rough host memory of a whole sweep: what stays in memory until the end (every
    reference's hand path and joint-velocity sums; every point's metrics, twice while
    the dataset is merged and once more as its netCDF bytes; the traced points'
    traces)."""
    cfg = sim_config(plan.spec)
    samples = cfg.steps(plant.dt) // cfg.decimation
    trials = protocol_config.schedule_of(plan, plant)
    recorded = trials.n if trials else 1
    refs = plan.n_refs * recorded * (samples * 3 * 4 + 16 * 4 + 1)
    per_point = len(metrics.METRIC_NAMES) * 4 * (3 if not trials else 3 + 1)
    points = plan.n_points * recorded * per_point
    traced = len(select_trace_points(plan)) * recorded * samples * TRACE_FLOATS * 4
    return int(refs + points + traced)


def host_memory_bytes() -> int | None:
    """The host memory available now (MemAvailable), else its physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def program_of(plan) -> str:
    """The one compiled program a sweep runs: with traces where ``[traces]`` selects any."""
    return "sweep_traced" if len(select_trace_points(plan)) else "sweep"


def cache_line(plan, plant, cfg, devices, layout) -> str:
    """Whether the sweep's program is in the persistent compilation cache (lowers it: seconds)."""
    engine = batch.Engine(plant, cfg, devices, log=None)
    flat, mask, _, _ = chunk_rows(plan, *layout["ranges"][0])
    size = layout["per_device"] * engine.n_devices
    trials = protocol_config.schedule_of(plan, plant)
    sc, axes = plan.scenarios(flat, plant, mask)
    found = engine.in_cache(
        program_of(plan), sc, axes, size=size, trials=trials and trials.args(mask, sc.learnt)
    )
    if found is None:
        return (
            "  compilation cache: off (or not readable by this JAX): the run compiles its program"
        )
    if found:
        return "  compilation cache: the program is cached: the run starts without compiling"
    return (
        "  compilation cache: the program is not cached: the run compiles it first "
        "(tens of seconds), later runs of this shape reuse it"
    )


def _short(v):
    if isinstance(v, (list, np.ndarray)):
        return json.dumps(np.round(np.asarray(v, float), 4).tolist())
    return f"{v:g}" if isinstance(v, float) else str(v)


def estimate_bytes_per_rollout(plant, cfg, traced=False) -> int:
    """Rough device memory of one rollout in a batch (carry, paths, traces, temporaries)."""
    carry = chain.State.floats(plant.mj_model) * plant.qpos0.dtype.itemsize
    if cfg.dynamics == "mjx":  # the state keeps MJX's Data too
        carry += sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(plant.mjx[1]))
    samples = cfg.steps(plant.dt) // cfg.decimation
    per_sample = 3 + (TRACE_FLOATS if traced else 0)
    return int(4 * carry + 3 * samples * per_sample * 4)


def plan_summary(plan, layout) -> dict:
    return {
        "dims": dict(zip(plan.dims, plan.shape)),
        "axes": [{"dim": a.dim, "keys": list(a.keys), "values": a.values} for a in plan.axes],
        "targets": plan.targets.tolist(),
        "dropped_targets": [{"offset": t, "reason": r} for t, r in plan.dropped],
        "seeds": plan.seeds.tolist(),
        "fixed": plan.spec.fixed,
        "rollouts": plan.n_points,
        "references": plan.n_refs,
        "chunk_size": layout["size"],
        "chunks": len(layout["ranges"]),
    }


def select_trace_points(plan) -> np.ndarray:
    """Flat indices of the points ``[traces] match`` selects (empty without it)."""
    match = plan.spec.traces.get("match")
    if match is None:
        return np.zeros(0, int)
    coords = grid.coordinates(plan)
    mask = np.ones(plan.shape, bool)
    for dim, want in match.items():
        if dim not in plan.dims:
            raise ConfigError(
                f"traces.match.{dim}: not a dimension of this sweep ({', '.join(plan.dims)})"
            )
        pos = plan.dims.index(dim)
        values = np.asarray(coords[dim][1])
        wants = want if isinstance(want, list) else [want]
        hit = np.zeros(len(values), bool)
        for w in wants:
            close = np.isclose(values, w) if values.dtype.kind == "f" else values == w
            if not close.any():
                raise ConfigError(
                    f"traces.match.{dim} = {w!r}: no such value; {dim} has "
                    f"{', '.join(_short(v) for v in values[:8])}"
                )
            hit |= close
        shape = [1] * len(plan.dims)
        shape[pos] = len(values)
        mask &= hit.reshape(shape)
    flat = np.flatnonzero(mask.ravel())
    limit = plan.spec.traces["limit"]
    if len(flat) > limit:
        raise ConfigError(
            f"[traces]: match selects {len(flat)} points, more than traces.limit = {limit}; "
            "narrow traces.match or raise traces.limit"
        )
    return flat


def chunk_rows(plan, start, stop):
    """The chunk's rows: ``(flat points, transparent mask, ref indices, point indices)``."""
    rows = np.arange(start, stop)
    is_ref = rows < plan.n_refs
    refs, points = rows[is_ref], rows[~is_ref] - plan.n_refs
    flat = np.concatenate([plan.ref_representative(refs), points])
    return flat, is_ref, refs, points

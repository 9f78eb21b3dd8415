"""Run a sweep: thousands of rollouts in compiled, sharded chunks; resumable.

A sweep is one pass of the batch engine (``sim.batch``) over one compiled
program and one chunk shape (the last chunk is padded, never recompiled). Its
rows are the transparent-mode (k = 0) references of the reference points
(non-controller axes x target x rep) first, then every point; a point's
hand-path deviation is scored on the host, against its reference's path, as
soon as its chunk is back (its reference ran in the same chunk or before).
With ``[traces]``, the program also records 100 Hz traces and the chunks keep
those of the selected points.

The chunk layout (rows per chunk, the ranges) is fixed when a run starts and
recorded in its manifest; ``--resume`` uses the recorded layout whatever
devices the resuming machine has, re-runs every chunk whose file is missing or
fails a verified load, and a second process writing the same run directory is
refused (``rundir.lock``). With ``jax.distributed`` initialised first, the same
code spans several hosts: every process builds the same plan, contributes its
devices' shards, and process 0 scores and writes the files.
"""

import contextlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np
from jax.experimental import multihost_utils

import absynth
from absynth.sim import batch, learning, metrics
from absynth.sim import plant as plant_lib
from absynth.sim.types import Trace
from absynth.store import datasets, rundir, tomlfile
from absynth.study.commands.progress import Progress
from absynth.study.config import grid, protocol_config
from absynth.study.config.schema import ConfigError
from absynth.study.config.sweep_file import sim_config

REF_KEYS = ("ref_hand", "ref_qdot_outer", "ref_diverged")
TRACE_KEYS = tuple(f"trace_{f}" for f in Trace._fields) + ("trace_hand", "trace_window")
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


BENCHMARKS = absynth.CHECKOUT / "benchmarks" / "results"
MEASURED = {"cpu": "cpu.json", "gpu": "h100.json"}  # benchmarks/throughput.py's results


def time_estimate(plan, plant, layout, n_trials=1) -> str:
    """The run's time from the benchmark's measured rate on this kind of device, if any."""
    platform = jax.devices()[0].platform
    path = BENCHMARKS / MEASURED.get(platform, "-")
    try:
        bench = json.loads(path.read_text())
        rows = [r for r in bench["rows"] if r.get("steps_per_s")]
        row = max(
            (r for r in rows if r["batch"] <= layout["per_device"]),
            key=lambda r: r["batch"],
            default=min(rows, key=lambda r: r["batch"]),
        )
    except (OSError, ValueError, KeyError):
        return f"  time: no measured rate for {platform} here (benchmarks/results/)"
    steps = (plan.n_refs + plan.n_points) * n_trials * sim_config(plan.spec).steps(plant.dt)
    run_s = steps / (row["steps_per_s"] * len(jax.devices()))
    return (
        f"  time: ~{run_s + row['compile_s']:.0f} s ({row['compile_s']:.0f} s compiling, "
        f"{run_s:.0f} s running at {row['steps_per_s']:.3g} steps/s, the rate "
        f"benchmarks/results/{path.name} measured at batch {row['batch']} on "
        f"{bench.get('device', platform)}, {bench.get('date', '?')})"
    )


def check_memory(plan, plant, layout, force: bool):
    """Refuse a chunk the device cannot hold (the estimate of ``describe``), unless forced."""
    per = estimate_bytes_per_rollout(
        plant, sim_config(plan.spec), program_of(plan) == "sweep_traced"
    )
    need, have = per * layout["size"], device_memory_bytes()
    if have and need > have and not force:
        from absynth.study.config.schema import ConfigError

        raise ConfigError(
            f"run.chunk_size: a chunk of {layout['size']} needs ~{need / 2**20:.0f} MiB, more "
            f"than the device's {have / 2**20:.0f} MiB; lower run.chunk_size, or pass --force"
        )


def program_of(plan) -> str:
    """The one compiled program a sweep runs: with traces where ``[traces]`` selects any."""
    return "sweep_traced" if len(select_trace_points(plan)) else "sweep"


def cache_line(plan, plant, cfg, devices, layout) -> str:
    """Whether the sweep's program is in the persistent compilation cache (lowers it: seconds)."""
    engine = batch.Engine(plant, cfg, devices, log=None)
    flat, mask, _, _ = _rows(plan, *layout["ranges"][0])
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
    d = plant_lib.initial_data(plant, np.zeros(4), np.zeros(4))
    carry = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(d))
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
        ("unstable", "the field oscillated from step to step: lower controller.k or sim.dt"),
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


# --- running ----------------------------------------------------------------


def run(
    spec, run_dir: Path, *, resume=False, dry_run=False, stream=None, check=None, force=False
) -> Path:
    """Run (or resume) a sweep into ``run_dir``; returns the path of metrics.nc."""
    stream = sys.stderr if stream is None else stream  # the one at call time
    writer = jax.process_index() == 0
    run_dir = Path(run_dir)
    with contextlib.ExitStack() as held:
        # Refuse an occupied --out, or a run another process is writing, before any work.
        if writer and not dry_run:
            rundir.check_run_dir(run_dir, resume)
            if resume:
                held.enter_context(rundir.lock(run_dir))
        return _run(spec, run_dir, resume, dry_run, stream, check, writer, held, force)


def _run(spec, run_dir, resume, dry_run, stream, check, writer, held, force=False):
    plant = plant_lib.build_plant(dt=spec.sim["dt"])
    cfg = sim_config(spec)
    devices = jax.devices()
    plan = grid.make_plan(spec, check=check)
    layout = chunk_layout(plan, per_device_chunk(spec, devices), len(devices))
    if dry_run:
        print(describe(plan, plant, layout))
        print(cache_line(plan, plant, cfg, devices, layout))
        return None
    check_memory(plan, plant, layout, force)
    manifest, layout = _start(spec, plan, run_dir, resume, writer, devices, layout, held)
    engine = batch.Engine(plant, cfg, devices, log=stream)
    t_start = time.perf_counter()
    try:
        parts, ref_diverged, traced = _pass(engine, plan, layout, run_dir, writer, stream)
        if writer:
            ds = merge(plan, parts, ref_diverged)
            rundir.atomic_write_bytes(run_dir / "metrics.nc", datasets.to_netcdf(ds))
            if traced is not None:
                rundir.atomic_write_bytes(run_dir / "traces.nc", datasets.to_netcdf(traced))
    except BaseException as e:
        manifest["status"] = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
        manifest["error"] = repr(e)[:500]
        if writer:
            rundir.write_manifest(run_dir, manifest)
        raise
    wall = time.perf_counter() - t_start
    compile_total = sum(engine.compile_s.values())
    manifest.update(
        status="complete",
        diverged=int(ds["diverged"].values.sum()) if writer else None,
        unstable=int(np.nansum(ds["unstable"].values)) if writer else None,
        unfinished=int(np.nansum(ds["unfinished"].values)) if writer else None,
        timings={
            "compile_s": engine.compile_s,
            "run_s": wall - compile_total,
            "wall_s": wall,
            "rollouts_per_s": manifest["rollouts"]
            * manifest["trials_per_point"]
            / max(wall - compile_total, 1e-9),
        },
    )
    mem = jax.local_devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in mem:
        manifest["peak_device_memory_bytes"] = mem["peak_bytes_in_use"]
    if writer:
        rundir.write_manifest(run_dir, manifest)
        print(summary(ds, manifest, run_dir), file=stream)
    return run_dir / "metrics.nc"


def _start(spec, plan, run_dir, resume, writer, devices, layout, held):
    """Start the run directory (process 0) and its manifest, or take up the resumed
    run's (with its own chunk layout): ``(manifest, layout)``."""
    config_hash = spec.config_hash()
    trials = protocol_config.trials(spec.protocol, 1)[0] if spec.protocol else None
    fields = dict(
        rollouts=plan.n_points,
        references=plan.n_refs,
        trials_per_point=1 if trials is None else len(trials.k),  # practice trials included
        layout=layout,
        process_count=jax.process_count(),
        dropped_targets=[{"offset": t, "reason": r} for t, r in plan.dropped],
    )
    if not resume:
        if not writer:
            return fields, layout
        manifest = rundir.start(
            run_dir,
            "sweep",
            name=spec.name,
            seed=spec.run["seed"],
            config_hash=config_hash,
            config=spec.effective,
            devices=devices,
            resumable=True,
            hold=held,
            **fields,
        )
        rundir.atomic_write_json(run_dir / "plan.json", plan_summary(plan, layout))
        return manifest, layout
    if writer:
        rundir.prepare_run_dir(run_dir, resume=True)
    manifest = rundir.read_manifest(run_dir) if writer else {"config_hash": config_hash}
    if manifest["config_hash"] != config_hash:
        raise ConfigError(
            f"{run_dir}: its config (hash {manifest['config_hash']}) differs from this one "
            f"({config_hash}); a run is resumed only with its own config"
        )
    if writer:
        layout = manifest.get("layout", layout)
        if "per_device" not in layout:
            raise ConfigError(
                f"{run_dir}: started by an older absynth (a reference pass and a main "
                "pass); it cannot be resumed by this one: run the sweep again"
            )
    if jax.process_count() > 1:
        layout = multihost_utils.broadcast_one_to_all(json.dumps(layout))
    manifest["status"] = "running"
    manifest.setdefault("resumed", []).append(
        {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "devices": rundir.device_names(devices)}
    )
    manifest.update(fields | {"layout": layout})
    if writer:
        rundir.atomic_write_text(run_dir / "config.toml", tomlfile.dumps(spec.effective))
        rundir.atomic_write_json(run_dir / "plan.json", plan_summary(plan, layout))
        rundir.write_manifest(run_dir, manifest)
    return manifest, layout


def _finished(run_dir, ranges, expected, writer, identity):
    """The chunks already on disk, whole and this run's, ``{i: arrays}`` (process 0
    reads them)."""
    done = {}
    if writer:
        for i in range(len(ranges)):
            part = rundir.load_chunk(rundir.chunk_path(run_dir, i), expected(i), identity(i))
            if part is not None:
                done[i] = part
    if jax.process_count() > 1:
        have = np.zeros(len(ranges), bool)
        have[list(done)] = True
        have = np.asarray(multihost_utils.broadcast_one_to_all(have))
        done = {i: done.get(i) for i in np.flatnonzero(have)}
    return done


def _rows(plan, start, stop):
    """The chunk's rows: ``(flat points, transparent mask, ref indices, point indices)``."""
    rows = np.arange(start, stop)
    is_ref = rows < plan.n_refs
    refs, points = rows[is_ref], rows[~is_ref] - plan.n_refs
    flat = np.concatenate([plan.ref_representative(refs), points])
    return flat, is_ref, refs, points


def _pass(engine, plan, layout, run_dir, writer, stream):
    """Run every chunk not on disk; ``(metrics per chunk, reference diverged, traces)``.

    Process 0 gets the data (the others Nones): the references' hand paths stay
    in memory, so each chunk's points are scored against them before its file
    is written, and a resumed run reads them back from the chunks on disk. With
    a ``[protocol]``, every lane is a protocol of ordered trials (references:
    the same protocol at k = 0) and each point's trial is scored against its
    reference's same trial.
    """
    ranges = layout["ranges"]
    size = layout["per_device"] * engine.n_devices  # the recorded lanes on every device
    selected = select_trace_points(plan)
    program = program_of(plan)
    dt, cfg = engine.plant.dt, engine.cfg
    trials = protocol_config.schedule_of(plan, engine.plant)
    per_point = metrics.METRIC_NAMES + (protocol_config.LEARNING_KEYS if trials else ())

    def expected(i):
        _, _, refs, points = _rows(plan, *ranges[i])
        n_traced = int(np.isin(points, selected).sum())
        return (
            dict.fromkeys(REF_KEYS, len(refs))
            | dict.fromkeys(per_point, len(points))
            | (dict.fromkeys(TRACE_KEYS, n_traced) if len(selected) else {})
        )

    familiar = None
    if trials is None and plan.spec.run["familiarisation"]:
        familiar = _familiarise(engine, plan, program, size, run_dir, writer)

    def scenarios(flat, mask, refs, points):
        if familiar is None:  # naive (a protocol's practice trials familiarise its lanes)
            return plan.scenarios(flat, engine.plant, mask)
        of = np.concatenate([refs, plan.ref_index(points)])
        learnt = jax.tree_util.tree_map(lambda x: x[of], familiar)
        return plan.scenarios(flat, engine.plant, mask, learnt)

    def simulate(flat, mask, refs, points):
        """The chunk's rows, finished: each point scored against its reference (which
        ran in this chunk, ahead of it, or before), each reference against itself."""
        of = np.concatenate([refs, plan.ref_index(points)])

        def against(rows):  # this chunk's references first: its points may need them
            ref_hand[refs], ref_diverged[refs] = rows["hand"][mask], rows["diverged"][mask]
            ref_qdot_outer[refs] = rows["qdot_outer"][mask]
            return {"hand": ref_hand[of], "qdot_outer": ref_qdot_outer[of]}

        sc, axes = scenarios(flat, mask, refs, points)
        if trials is None:
            return engine.run(program, sc, axes, size=size, reference=against)
        return trials.run(engine, program, sc, axes, mask, size, reference=against)

    identity = lambda i: {"chunk_index": i, "config_hash": plan.spec.config_hash()}  # noqa: E731
    done = _finished(run_dir, ranges, expected, writer, identity)
    todo = [i for i in range(len(ranges)) if i not in done]
    if todo:  # compile before the clock of the progress line starts
        flat, mask, refs, points = _rows(plan, *ranges[todo[0]])
        sc, axes = scenarios(flat, mask, refs, points)
        trial_args = trials and trials.args(mask, sc.learnt)
        engine.compile(program, sc, axes, size=size, trials=trial_args)
    n_samples = cfg.steps(dt) // cfg.decimation
    per_trial = (trials.n,) if trials else ()
    ref_hand = np.zeros((plan.n_refs,) + per_trial + (n_samples, 3), np.float32)
    ref_qdot_outer = np.zeros((plan.n_refs,) + per_trial + (4, 4), np.float32)
    ref_diverged = np.zeros((plan.n_refs,) + per_trial, bool)
    parts, traces = {}, {}
    label = f"sweep ({plan.n_refs} references first)"
    unit = f"protocols of {trials.n_trials} trials" if trials else "rollouts"
    progress = Progress(plan.n_refs + plan.n_points, unit, label, stream)
    for i, (start, stop) in enumerate(ranges):
        flat, mask, refs, points = _rows(plan, start, stop)
        if i in todo:
            out = simulate(flat, mask, refs, points)
            part = None
            if writer:
                part = _chunk_file(out, mask, points, selected)
                rundir.atomic_write_npz(rundir.chunk_path(run_dir, i), part | identity(i))
        else:
            part = done[i]
            if part is not None:  # None: another process's copy
                ref_hand[refs], ref_diverged[refs] = part["ref_hand"], part["ref_diverged"]
                ref_qdot_outer[refs] = part["ref_qdot_outer"]
        if part is not None:
            parts[i] = {k: part[k] for k in per_point}
            if len(selected):
                traces[i] = {k: part[k] for k in TRACE_KEYS}
        progress.update(stop - start, counted=i in todo)
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices("absynth chunk files written")
    if not writer:
        return None, None, None
    traced = None
    if len(selected):
        rows = {k: np.concatenate([traces[i][k] for i in range(len(ranges))]) for k in TRACE_KEYS}
        trace = Trace(*(rows[f"trace_{f}"] for f in Trace._fields))
        traced = traces_dataset(  # chunk by chunk, the selected points in ascending order
            plan, selected, trace, rows["trace_hand"], rows["trace_window"], dt, cfg
        )
    return [parts[i] for i in range(len(ranges))], ref_diverged, traced


def _chunk_file(out, mask, points, selected):
    """A chunk's file: its references' paths, its points' finished metrics (and their
    learning, and the selected points' traces)."""
    rows = jax.tree_util.tree_map(lambda x: x[~mask], out)
    part = {
        "ref_hand": out["hand"][mask],
        "ref_qdot_outer": out["qdot_outer"][mask],
        "ref_diverged": out["diverged"][mask],
    }
    part |= {k: rows[k] for k in metrics.METRIC_NAMES}
    part |= {k: rows[k] for k in protocol_config.LEARNING_KEYS if k in rows}
    if len(selected):
        keep = np.isin(points, selected)
        for f in Trace._fields:
            part[f"trace_{f}"] = getattr(rows["trace"], f)[keep]
        part["trace_hand"], part["trace_window"] = rows["hand"][keep], rows["reach_window"][keep]
    return part


def _familiarise(engine, plan, program, size, run_dir, writer):
    """Every reference's subject after ``run.familiarisation`` practice trials
    (``Engine.familiarise``), host arrays.

    The references' naive transparent reaches run first, through the sweep's own
    program and chunk shape; their result is kept in the run directory
    (``familiarised.npz``), so a resume does not run them again.
    """
    path = Path(run_dir) / "familiarised.npz"
    n = plan.n_refs
    shapes = {
        "device_fast": (n, 4, learning.N_FEATURES),
        "device_slow": (n, 4, learning.N_FEATURES),
    }
    shapes["synergy_shift"] = (n, 4)
    if jax.process_count() == 1:  # (several processes run it again, all together)
        kept = rundir.load_chunk(path, {k: v[0] for k, v in shapes.items()})
        if kept is not None and all(kept[k].shape == v for k, v in shapes.items()):
            return learning.LearnerState(**{k: kept[k] for k in shapes})
    fits = []
    for start in range(0, n, size):
        refs = np.arange(start, min(start + size, n))
        flat = plan.ref_representative(refs)
        sc, axes = plan.scenarios(flat, engine.plant, np.ones(len(refs), bool))
        fits.append(engine.run(program, sc, axes, size=size)["device_fit"])
    subjects = batch.per_row(*_subjects(plan, engine.plant), n)
    state = batch.familiarised(np.concatenate(fits), subjects, plan.spec.run["familiarisation"])
    if writer:
        rundir.atomic_write_npz(path, state._asdict())
    return state


def _subjects(plan, plant):
    """Every reference's subject parameters and their in_axes."""
    sc, axes = plan.scenarios(plan.ref_representative(np.arange(plan.n_refs)), plant)
    return sc.subject, axes.subject


# --- datasets ---------------------------------------------------------------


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
    }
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


# --- text -------------------------------------------------------------------

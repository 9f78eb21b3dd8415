"""Run a sweep: thousands of rollouts in compiled, sharded chunks; resumable.

Two compiled functions serve a whole sweep, each ``jit(vmap(...))`` over one
chunk shape (the last chunk is padded, never recompiled):

* the reference pass: the transparent-mode (k = 0) reach of every reference
  point (non-controller axes x target x rep), returning its 100 Hz hand path;
* the main pass: every point's rollout and metrics, against its reference.

The batch axis of every chunk is sharded over all devices (``Mesh`` +
``NamedSharding``); leaves the sweep does not vary are replicated, unbatched.
With ``jax.distributed`` initialised first, the same code spans several hosts:
every process builds the same plan, contributes its devices' shards, and
process 0 writes the files.
"""

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from absynth.sim import metrics, rollout
from absynth.sim import plant as plant_lib
from absynth.store import rundir
from absynth.study import config as config_lib
from absynth.study import grid
from absynth.study.progress import Progress

FLOAT_METRICS = [m for m in metrics.METRIC_NAMES if m not in ("diverged", "diverged_step")]


def sim_config(spec) -> rollout.SimConfig:
    s = spec.sim
    return rollout.SimConfig(
        duration=s["duration"],
        max_delay=s["max_delay"],
        reach_margin=s["reach_margin"],
        speed_threshold=s["speed_threshold"],
        coupling_pair=tuple(s["coupling_pair"]),
    )


def chunk_size_for(spec, devices) -> int:
    """Rollouts per device per compiled batch: run.chunk_size, else by platform."""
    return spec.run.get("chunk_size") or (8192 if devices[0].platform == "gpu" else 256)


def build_plan(spec, devices=None, check=None):
    devices = devices or jax.devices()
    return grid.make_plan(spec, chunk_size_for(spec, devices), len(devices), check=check)


def describe(plan, plant) -> str:
    """The expanded plan, for --dry-run."""
    spec = plan.spec
    lines = [
        f"sweep {spec.name!r}: {plan.n_points} rollouts "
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
    n_main, n_ref = len(plan.chunks(plan.n_points)), len(plan.chunks(plan.n_refs))
    per = estimate_bytes_per_rollout(plant, sim_config(spec))
    size = plan.chunk_len(plan.n_points)
    lines.append(
        f"  chunks: {n_main} of {size} rollouts (+ {n_ref} reference chunks), "
        f"{sim_config(spec).steps(plant.dt)} steps each"
    )
    lines.append(
        f"  device memory per chunk: ~{per * size / 2**20:.0f} MiB "
        f"(estimate: {per / 1024:.1f} KiB per rollout)"
    )
    lines.append(f"  metrics.nc: ~{plan.n_points * len(metrics.METRIC_NAMES) * 4 / 2**20:.1f} MiB")
    return "\n".join(lines)


def _short(v):
    if isinstance(v, (list, np.ndarray)):
        return json.dumps(np.round(np.asarray(v, float), 4).tolist())
    return f"{v:g}" if isinstance(v, float) else str(v)


def estimate_bytes_per_rollout(plant, cfg) -> int:
    """Rough device memory of one rollout in a batch (carry, paths, temporaries)."""
    d = plant_lib.initial_data(plant, np.zeros(4), np.zeros(4))
    carry = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(d))
    path = cfg.steps(plant.dt) // cfg.decimation * 3 * 4
    return int(4 * carry + 3 * path)


# --- running ----------------------------------------------------------------


class Runner:
    """Compiled reference and main passes of one sweep, over the local mesh."""

    def __init__(self, plan, plant, cfg, devices=None):
        self.plan, self.plant, self.cfg = plan, plant, cfg
        self.devices = devices or jax.devices()
        self.mesh = Mesh(np.array(self.devices), ("batch",))
        self.batched = NamedSharding(self.mesh, PartitionSpec("batch"))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())
        self.compile_s = {}
        self._ref_fn = self._main_fn = self._trace_fn = None

    def _put(self, tree, axes):
        def put(ax, x):
            x = np.asarray(x)
            if x.dtype == np.float64:
                x = x.astype(jnp.result_type(float))
            sharding = self.batched if ax == 0 else self.replicated
            return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

        return jax.tree_util.tree_map(put, axes, tree, is_leaf=lambda x: x is None)

    def _compile(self, name, fn, in_axes, args):
        t0 = time.perf_counter()
        compiled = jax.jit(jax.vmap(fn, in_axes=in_axes)).lower(*args).compile()
        self.compile_s[name] = time.perf_counter() - t0
        print(f"compiled the {name} pass in {self.compile_s[name]:.1f} s", file=sys.stderr)
        return compiled

    @staticmethod
    def _padded(start, stop, size):
        flat = np.arange(start, stop)
        return np.concatenate([flat, np.full(size - len(flat), stop - 1)])

    def _reference_args(self, ref_flat):
        points = self.plan.ref_representative(ref_flat)
        sc, axes = self.plan.scenarios(points, self.plant, transparent=True)
        args = (self._put(sc, axes),)
        if self._ref_fn is None:

            def ref(s):
                out = rollout.rollout(self.plant, self.cfg, s)
                return out.hand, out.sums.diverged

            self._ref_fn = self._compile("reference", ref, (axes,), args)
        return args

    def _main_args(self, flat, ref_hand):
        sc, axes = self.plan.scenarios(flat, self.plant)
        args = (self._put(sc, axes), self._put(ref_hand, 0))
        if self._main_fn is None:

            def point(s, ref):
                out = rollout.rollout(self.plant, self.cfg, s)
                return metrics.reach_metrics(out, ref, self.cfg, self.plant.dt)

            self._main_fn = self._compile("main", point, (axes, 0), args)
        return args

    def references(self, ref_flat):
        """Hand paths (n, S, 3) and divergence of the given reference points."""
        out = self._ref_fn(*self._reference_args(ref_flat))
        return tuple(self._fetch(x) for x in out)

    def main(self, flat, ref_hand):
        """Metrics of the given points, against their references' hand paths."""
        out = self._main_fn(*self._main_args(flat, ref_hand))
        return {k: self._fetch(v) for k, v in out.items()}

    def traces(self, flat):
        """100 Hz traces of the given points (one compiled batch of their count)."""
        rec = dataclasses.replace(self.cfg, record=True)
        n_dev = len(self.devices)
        pad = -len(flat) % n_dev
        flat = np.concatenate([flat, np.full(pad, flat[-1])])
        sc, axes = self.plan.scenarios(flat, self.plant)
        args = (self._put(sc, axes),)

        def trace(s):
            out = rollout.rollout(self.plant, rec, s)
            return out.trace, out.hand, out.reach_window

        fn = self._compile("trace", trace, (axes,), args)
        n = len(flat) - pad
        return jax.tree_util.tree_map(lambda x: self._fetch(x)[:n], fn(*args))

    @staticmethod
    def _fetch(x):
        if jax.process_count() > 1:
            x = multihost_utils.process_allgather(x, tiled=True)
        return np.asarray(x)


def run(spec, run_dir: Path, *, resume=False, dry_run=False, stream=sys.stderr, check=None) -> Path:
    """Run (or resume) a sweep into ``run_dir``; returns the path of metrics.nc."""
    plant = plant_lib.build_plant(dt=spec.sim["dt"])
    cfg = sim_config(spec)
    devices = jax.devices()
    plan = build_plan(spec, devices, check=check)
    if dry_run:
        print(describe(plan, plant))
        return None
    writer = jax.process_index() == 0
    run_dir = Path(run_dir)
    if writer:
        rundir.prepare_run_dir(run_dir, resume)
    config_hash = spec.config_hash()
    if resume:
        manifest = rundir.read_manifest(run_dir) if writer else {"config_hash": config_hash}
        if manifest["config_hash"] != config_hash:
            raise config_lib.ConfigError(
                f"{run_dir}: its config (hash {manifest['config_hash']}) differs from this one "
                f"({config_hash}); a run is resumed only with its own config"
            )
        manifest["status"] = "running"
        manifest.setdefault("resumed", []).append(time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    else:
        manifest = rundir.new_manifest("sweep", spec, devices, config_hash)
    manifest.update(
        rollouts=plan.n_points,
        references=plan.n_refs,
        chunk_size=plan.chunk_size,
        process_count=jax.process_count(),
        dropped_targets=[{"offset": t, "reason": r} for t, r in plan.dropped],
    )
    if writer:
        rundir.atomic_write_text(run_dir / "config.toml", config_lib.dumps_toml(spec.effective))
        rundir.atomic_write_json(run_dir / "plan.json", plan_summary(plan))
        rundir.atomic_write_json(run_dir / "manifest.json", manifest)

    runner = Runner(plan, plant, cfg, devices)
    t_start = time.perf_counter()
    try:
        ref_hand, ref_diverged = _reference_pass(runner, plan, run_dir, writer, stream)
        _main_pass(runner, plan, run_dir, writer, ref_hand, stream)
        ds = merge(plan, run_dir, ref_diverged)
        if writer:
            rundir.atomic_write_bytes(
                run_dir / "metrics.nc", ds.to_netcdf(engine=rundir.NETCDF_ENGINE)
            )
        selected = select_trace_points(plan)
        if len(selected):
            tr, hand, window = runner.traces(selected)
            if writer:
                rundir.atomic_write_bytes(
                    run_dir / "traces.nc",
                    traces_dataset(plan, selected, tr, hand, window, plant.dt, cfg).to_netcdf(
                        engine=rundir.NETCDF_ENGINE
                    ),
                )
    except BaseException as e:
        manifest["status"] = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
        manifest["error"] = repr(e)[:500]
        if writer:
            rundir.atomic_write_json(run_dir / "manifest.json", manifest)
        raise
    wall = time.perf_counter() - t_start
    compile_total = sum(runner.compile_s.values())
    diverged = int(ds["diverged"].values.sum()) if writer else None
    manifest.update(
        status="complete",
        diverged=diverged,
        timings={
            "compile_s": runner.compile_s,
            "run_s": wall - compile_total,
            "wall_s": wall,
            "rollouts_per_s": plan.n_points / max(wall - compile_total, 1e-9),
        },
    )
    mem = jax.local_devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in mem:
        manifest["peak_device_memory_bytes"] = mem["peak_bytes_in_use"]
    if writer:
        rundir.atomic_write_json(run_dir / "manifest.json", manifest)
        print(summary(ds, manifest, run_dir), file=stream)
    return run_dir / "metrics.nc"


def _todo(run_dir, kind, n_chunks, writer):
    """Chunks still to run. Process 0 decides (it alone reads the run directory)."""
    todo = np.zeros(n_chunks, bool)
    if writer:
        todo = np.array(
            [not rundir.chunk_path(run_dir, kind, i).exists() for i in range(n_chunks)], bool
        )
    if jax.process_count() > 1:
        todo = np.asarray(multihost_utils.broadcast_one_to_all(todo))
    return [int(i) for i in np.flatnonzero(todo)]


def _reference_pass(runner, plan, run_dir, writer, stream):
    chunks = plan.chunks(plan.n_refs)
    size = plan.chunk_len(plan.n_refs)
    todo = _todo(run_dir, "ref", len(chunks), writer)
    if todo:  # compile before the clock of the progress line starts
        runner._reference_args(runner._padded(*chunks[todo[0]], size))
    progress = Progress(plan.n_refs, "references", "transparent", stream)
    hand = np.zeros(
        (plan.n_refs, runner.cfg.steps(runner.plant.dt) // runner.cfg.decimation, 3), np.float32
    )
    diverged = np.zeros(plan.n_refs, bool)
    for i, (start, stop) in enumerate(chunks):
        path = rundir.chunk_path(run_dir, "ref", i)
        if i in todo:
            h, dv = runner.references(runner._padded(start, stop, size))
            part = {"hand": h[: stop - start], "diverged": dv[: stop - start]}
            if writer:
                rundir.atomic_write_npz(path, part)
        elif writer:
            part = rundir.load_npz(path)
        else:
            continue  # filled in by process 0's broadcast below
        hand[start:stop], diverged[start:stop] = part["hand"], part["diverged"]
        progress.update(stop - start, counted=i in todo)
    if jax.process_count() > 1:
        hand, diverged = (
            np.asarray(x) for x in multihost_utils.broadcast_one_to_all((hand, diverged))
        )
    return hand, diverged


def _main_pass(runner, plan, run_dir, writer, ref_hand, stream):
    chunks = plan.chunks(plan.n_points)
    size = plan.chunk_len(plan.n_points)
    todo = _todo(run_dir, "chunk", len(chunks), writer)
    if todo:
        flat = runner._padded(*chunks[todo[0]], size)
        runner._main_args(flat, ref_hand[plan.ref_index(flat)])
    progress = Progress(plan.n_points, "rollouts", "sweep", stream)
    for i, (start, stop) in enumerate(chunks):
        if i not in todo:
            progress.update(stop - start, counted=False)
            continue
        flat = runner._padded(start, stop, size)
        out = runner.main(flat, ref_hand[plan.ref_index(flat)])
        if writer:
            rundir.atomic_write_npz(
                rundir.chunk_path(run_dir, "chunk", i),
                {k: v[: stop - start] for k, v in out.items()},
            )
        progress.update(stop - start)
    _sync()


def _sync():
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices("absynth chunk files written")


# --- datasets ---------------------------------------------------------------


def coordinates(plan):
    """xarray coordinates of the plan's dimensions."""
    coords = {}
    for a in plan.axes:
        scalar_single = len(a.keys) == 1 and np.ndim(a.values[a.keys[0]][0]) == 0
        if scalar_single:
            coords[a.dim] = (a.dim, np.asarray(a.values[a.keys[0]]))
            continue
        coords[a.dim] = (a.dim, np.arange(a.n))
        for key in a.keys:
            name = key.split(".")[1]
            name = f"{name}_value" if name == a.dim else name
            vals = np.asarray(a.values[key])
            extra = tuple(f"{name}_{i}" for i in range(vals.ndim - 1))
            if key == "controller.C":
                extra = ("C_row", "joint")[-(vals.ndim - 1) :] if vals.ndim == 3 else extra
            coords[name] = ((a.dim,) + extra, vals)
    coords["target"] = ("target", np.arange(len(plan.targets)))
    for i, ax in enumerate("xyz"):
        coords[f"target_{ax}"] = ("target", plan.targets[:, i])
    coords["rep"] = ("rep", np.arange(plan.shape[-1]))
    coords["seed"] = ("rep", plan.seeds.astype(np.int32))
    return coords


def merge(plan, run_dir, ref_diverged):
    """The metrics of every chunk as one labelled xarray Dataset."""
    import xarray as xr

    parts = [
        rundir.load_npz(rundir.chunk_path(run_dir, "chunk", i))
        for i in range(len(plan.chunks(plan.n_points)))
    ]
    data = {
        k: np.concatenate([p[k] for p in parts]).reshape(plan.shape) for k in metrics.METRIC_NAMES
    }
    # A diverged rollout (or one whose reference diverged) is data, never an average.
    ref_bad = ref_diverged[plan.ref_index(np.arange(plan.n_points))].reshape(plan.shape)
    excluded = data["diverged"].astype(bool) | ref_bad
    ds = xr.Dataset(coords=coordinates(plan))
    for name in metrics.METRIC_NAMES:
        meta = metrics.METRICS[name]
        values = data[name]
        if name in FLOAT_METRICS:
            values = np.where(excluded, np.nan, values).astype(np.float32)
        elif name == "diverged":
            values = values.astype(bool)
        else:
            values = values.astype(np.int32)
        ds[name] = (plan.dims, values, {"units": meta.unit, "description": meta.description})
    ds["reference_diverged"] = (
        plan.dims,
        ref_bad,
        {"description": "the transparent reference of this point diverged (metrics set to NaN)"},
    )
    ds.attrs = {
        "title": f"absynth sweep {plan.spec.name}",
        "config_hash": plan.spec.config_hash(),
        "config": json.dumps(plan.spec.effective, sort_keys=True),
        "absynth_version": rundir.versions()["absynth"],
        "note": "float metrics of diverged rollouts are NaN (excluded from aggregates)",
    }
    return ds


def plan_summary(plan) -> dict:
    return {
        "dims": dict(zip(plan.dims, plan.shape)),
        "axes": [{"dim": a.dim, "keys": list(a.keys), "values": a.values} for a in plan.axes],
        "targets": plan.targets.tolist(),
        "dropped_targets": [{"offset": t, "reason": r} for t, r in plan.dropped],
        "seeds": plan.seeds.tolist(),
        "fixed": plan.spec.fixed,
        "rollouts": plan.n_points,
        "references": plan.n_refs,
        "chunk_size": plan.chunk_size,
        "chunks": len(plan.chunks(plan.n_points)),
    }


def select_trace_points(plan) -> np.ndarray:
    """Flat indices of the points ``[traces] match`` selects (empty without it)."""
    match = plan.spec.traces.get("match")
    if match is None:
        return np.zeros(0, int)
    coords = coordinates(plan)
    mask = np.ones(plan.shape, bool)
    for dim, want in match.items():
        if dim not in plan.dims:
            raise config_lib.ConfigError(
                f"traces.match.{dim}: not a dimension of this sweep ({', '.join(plan.dims)})"
            )
        pos = plan.dims.index(dim)
        values = np.asarray(coords[dim][1])
        wants = want if isinstance(want, list) else [want]
        hit = np.zeros(len(values), bool)
        for w in wants:
            close = np.isclose(values, w) if values.dtype.kind == "f" else values == w
            if not close.any():
                raise config_lib.ConfigError(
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
        raise config_lib.ConfigError(
            f"[traces]: match selects {len(flat)} points, more than traces.limit = {limit}; "
            "narrow traces.match or raise traces.limit"
        )
    return flat


def condition_labels(plan, flat):
    """A readable label per point from its coordinates (rep left out: pointings pool)."""
    coords = coordinates(plan)
    idx = np.unravel_index(flat, plan.shape)
    labels = []
    for p in range(len(flat)):
        parts = []
        for pos, dim in enumerate(plan.dims[:-1]):
            i = idx[pos][p]
            if dim == "C" and "C_value" in coords:
                rows = np.asarray(coords["C_value"][1][i]).round(3)
                parts.append("C=[" + "; ".join(" ".join(f"{v:g}" for v in r) for r in rows) + "]")
            elif dim == "target" and plan.shape[pos] == 1:
                continue
            else:
                v = np.asarray(coords[dim][1])[i]
                parts.append(f"{dim}={v:g}" if v.dtype.kind == "f" else f"{dim}={v}")
        labels.append(" ".join(parts) or "all")
    return np.array(labels)


def traces_dataset(plan, flat, tr, hand, window, dt, cfg):
    import xarray as xr

    idx = np.unravel_index(flat, plan.shape)
    n_samples = hand.shape[1]
    coords = {
        "point": np.arange(len(flat)),
        "time": np.arange(n_samples) * cfg.decimation * dt,
        "joint": np.array(["q1", "q2", "q3", "q4"]),
        "xyz": np.array(["x", "y", "z"]),
    }
    all_coords = coordinates(plan)
    for pos, dim in enumerate(plan.dims):
        coords[f"{dim}_index"] = ("point", idx[pos])
        values = all_coords[dim][1]
        if np.ndim(values) == 1 and np.asarray(values).dtype.kind in "fiub":
            coords[f"{dim}"] = ("point", np.asarray(values)[idx[pos]])
    ds = xr.Dataset(coords=coords)
    units = {
        "q": "rad",
        "qdot": "rad/s",
        "qdot_est": "rad/s",
        "tau_c": "N m",
        "tau_m": "N m",
        "tau_h": "N m",
        "arm_q": "rad",
        "arm_qdot": "rad/s",
        "hand_vel": "m/s",
        "wrist": "m",
        "plan": "m",
        "cuff_force_upper": "N",
        "cuff_force_wrist": "N",
        "power": "W",
    }
    for name, values in tr._asdict().items():
        values = np.asarray(values, np.float32)
        dims = ("point", "time") + (
            ("joint",)
            if values.shape[-1:] == (4,) and values.ndim == 3
            else ("xyz",)
            if values.ndim == 3
            else ()
        )
        ds[name] = (dims, values, {"units": units.get(name, "-")})
    ds["hand"] = (("point", "time", "xyz"), np.asarray(hand, np.float32), {"units": "m"})
    ds["reach_window"] = (
        "point",
        np.asarray(window, np.float32),
        {"units": "s", "description": "the reaching phase: planned duration + sim.reach_margin"},
    )
    ds = ds.assign_coords(condition=("point", condition_labels(plan, flat)))
    ds.attrs = {"title": f"absynth traces {plan.spec.name}", "rate_hz": 1.0 / (cfg.decimation * dt)}
    return ds


def summary(ds, manifest, run_dir) -> str:
    n = int(np.prod([ds.sizes[d] for d in ds["diverged"].dims]))
    t = manifest["timings"]
    lines = [
        f"\n{n} rollouts in {t['wall_s']:.1f} s (compile "
        f"{sum(t['compile_s'].values()):.1f} s, run {t['run_s']:.1f} s"
        + (f", {t['rollouts_per_s']:.4g} rollouts/s" if t.get("rollouts_per_s") else "")
        + f"); diverged: {manifest['diverged']} (excluded from the means below)"
    ]
    for name in ("hand_path_dev_rms", "constraint_residual", "mean_power", "cuff_force_wrist"):
        v = ds[name].values
        lines.append(
            f"  {name:<22} mean {np.nanmean(v):.4g} {ds[name].attrs['units']}  "
            f"[{np.nanmin(v):.4g}, {np.nanmax(v):.4g}]"
        )
    lines.append(f"results: {run_dir}/metrics.nc")
    return "\n".join(lines)

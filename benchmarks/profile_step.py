"""Where one closed-loop control step's time goes on a device, and what bounds it.

    python benchmarks/profile_step.py [--batch 32768] [--unroll 1 10] [--duration 2.0]
        [--no-profile] [--out FILE.json]

For the compiled main pass of ``absynth sweep`` (the function
``benchmarks/throughput.py`` times), at one batch size:

cost       XLA's own cost analysis of the compiled program, per rollout and
           control step: floating-point operations and bytes its kernels read
           and write. XLA counts a loop body once, so the per-step figure is
           the difference between the inner scan unrolled 10 and 1 times,
           divided by 9 (exact: the unrolled body is 10 copies of one step).
bandwidth  a device-to-device copy of 1 GiB (bytes read + written per second):
           the ceiling that bytes per step turn into a floor on the step time.
variants   compile and median run time for each ``--unroll`` (control steps per
           inner-scan iteration; the same arithmetic, so the same results).
profile    one run under ``jax.profiler``: device kernels per control step,
           the device's busy share of the wall time, and the kernels that take
           the most time (names as XLA gives them).

Device, versions and every number go to ``--out`` (JSON); a summary is printed last.
"""

import argparse
import collections
import glob
import json
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import throughput as tp  # noqa: E402


def cost(compiled):
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {"flops": float(ca.get("flops", 0.0)), "bytes": float(ca.get("bytes accessed", 0.0))}


def copy_bandwidth(repeats=5):
    x = jnp.arange(1 << 28, dtype=jnp.float32)  # 1 GiB
    f = jax.jit(lambda x: x * 1.0001)
    t, _ = tp._median_time(partial(f, x), repeats)
    return 2 * x.nbytes / t


def profile(fn, steps):
    """Device kernels of one run of ``fn``: count, busy time, the costliest names.

    None where the trace has no device stream (a CPU).
    """
    from jax.profiler import ProfileData

    with tempfile.TemporaryDirectory() as tmp:
        jax.block_until_ready(fn())
        t0 = time.perf_counter()
        with jax.profiler.trace(tmp):
            jax.block_until_ready(fn())
        wall = time.perf_counter() - t0
        files = glob.glob(f"{tmp}/**/*.xplane.pb", recursive=True)
        data = ProfileData.from_file(files[0])
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        for line in plane.lines:
            if "stream" not in line.name.lower():
                continue
            for e in line.events:
                by_name[e.name][0] += 1
                by_name[e.name][1] += e.duration_ns * 1e-9
    if not by_name:
        return None  # no device plane: a CPU run's kernels are not traced as such
    count = sum(c for c, _ in by_name.values())
    busy = sum(t for _, t in by_name.values())
    top = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:15]
    return {
        "wall_s": wall,
        "device_busy_s": busy,
        "kernels": count,
        "kernels_per_step": count / steps,
        "distinct_kernels": len(by_name),
        "top": [{"name": k[:120], "count": c, "time_s": t} for k, (c, t) in top],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=32768, help="rollouts in the batch")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated reach [s]")
    ap.add_argument(
        "--unroll", type=int, nargs="+", default=[1, 10], help="inner-scan unroll factors to time"
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-profile", action="store_true", help="skip the kernel profile")
    ap.add_argument(
        "--sparse",
        choices=["auto", "dense", "sparse"],
        default="auto",
        help="inertia factorisation (default: the plant's choice)",
    )
    ap.add_argument("--out", type=Path, default=None, help="JSON file for every number")
    a = ap.parse_args(argv)

    import mujoco

    from absynth import plant as plant_lib

    sparse = {"auto": None, "dense": False, "sparse": True}[a.sparse]
    plant = plant_lib.build_plant(sparse_inertia=sparse)
    out = {
        "device": jax.devices()[0].device_kind,
        "date": time.strftime("%Y-%m-%d"),
        "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__},
        "batch": a.batch,
    }

    # Per-step cost from two short programs (unroll 1 and 10, one 10-step sample more).
    short = {}
    for u in (1, 10):
        runner, _, _ = tp.main_pass(plant, a.batch, 0.02, u)
        short[u] = cost(runner._main_fn)
    per = {k: (short[10][k] - short[1][k]) / 9 / a.batch for k in ("flops", "bytes")}
    out["per_rollout_step"] = per
    out["copy_bytes_per_s"] = bw = copy_bandwidth()
    floor = per["bytes"] / bw
    tp._say(
        f"per rollout step: {per['flops'] / 1e3:.1f} kFLOP, {per['bytes'] / 1e3:.1f} kB; "
        f"copy {bw / 1e9:.0f} GB/s -> floor {floor * 1e9:.1f} ns/step "
        f"({1 / floor / 1e6:.1f} M steps/s)"
    )

    out["variants"] = []
    for u in a.unroll:
        runner, args, compile_s = tp.main_pass(plant, a.batch, a.duration, u)
        fn = partial(runner._main_fn, *args)
        run_s, runs = tp._median_time(fn, a.repeats)
        steps = a.batch * runner.cfg.steps(plant.dt)
        row = {
            "unroll": u,
            "compile_s": compile_s,
            "run_s": run_s,
            "runs_s": runs,
            "steps_per_s": steps / run_s,
            "achieved_bytes_per_s": per["bytes"] * steps / run_s,
        }
        if not a.no_profile:
            row["profile"] = profile(fn, runner.cfg.steps(plant.dt))
        out["variants"].append(row)
        tp._say(
            f"unroll {u:>2}: compile {compile_s:5.1f} s  run {run_s:.3f} s  "
            f"{row['steps_per_s'] / 1e6:6.2f} M steps/s  "
            f"{row['achieved_bytes_per_s'] / 1e9:.0f} GB/s of XLA's counted bytes"
        )
        if row.get("profile"):
            p = row["profile"]
            tp._say(
                f"   {p['kernels_per_step']:.1f} kernels/step ({p['distinct_kernels']} distinct), "
                f"device busy {p['device_busy_s']:.3f} s of {p['wall_s']:.3f} s wall"
            )
            for t in p["top"][:8]:
                tp._say(f"   {t['time_s']:8.4f} s  {t['count']:>7}x  {t['name'][:70]}")

    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=1))
        tp._say(f"wrote {a.out}")


if __name__ == "__main__":
    main()

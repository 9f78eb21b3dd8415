"""Rollout throughput: compile and run time of batched reaches on the local device.

    python benchmarks/throughput.py --batch 1 256 [--duration 2.0] [--repeats 3]
                                    [--out benchmarks/results/NAME.json]

Times the full closed loop (ABLE + arm + cuffs + sensors + compensation +
subject + constraint field, metrics included) as one ``jit(vmap(...))`` per batch
size: compile time (lower + compile), then the median of ``--repeats`` runs
after one warm-up, each ended by ``block_until_ready``. Every rollout of a batch
has its own gains and noise seed, as in a sweep.
"""

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def batched_scenarios(p, n):
    from absynth import rollout

    base = rollout.make_scenario(p, C=jnp.array([[0.0, 1.0, 0.0, 3.0]]))
    sc = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), base)
    k = jnp.linspace(0.0, 2.0, n)
    eps = jnp.tile(jnp.array([0.0, 0.5, 0.8, 1.0]), n // 4 + 1)[:n]
    return sc._replace(field=sc.field._replace(k=k, eps=eps), seed=jnp.arange(n, dtype=jnp.uint32))


def time_batch(p, cfg, n, repeats):
    from absynth import metrics, rollout

    samples = cfg.steps(p.dt) // cfg.decimation

    def reach(sc):
        out = rollout.rollout(p, cfg, sc)
        return metrics.reach_metrics(out, jnp.zeros((samples, 3), out.hand.dtype), cfg, p.dt)

    fn = jax.jit(jax.vmap(reach))
    sc = batched_scenarios(p, n)
    t0 = time.perf_counter()
    compiled = fn.lower(sc).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(sc))  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(sc))
        runs.append(time.perf_counter() - t0)
    run_s = statistics.median(runs)
    steps = n * cfg.steps(p.dt)
    stats = jax.devices()[0].memory_stats() or {}
    return {
        "batch": n,
        "compile_s": compile_s,
        "run_s": run_s,
        "runs_s": runs,
        "steps_per_s": steps / run_s,
        "reaches_per_s": n / run_s,
        "peak_memory_bytes": stats.get("peak_bytes_in_use"),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 256], help="batch sizes")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time per reach [s]")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per batch size (median)")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    ap.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use the persistent compilation cache (honest compile times)",
    )
    args = ap.parse_args(argv)

    import mujoco

    from absynth import plant, rollout, runtime

    if not args.no_cache:
        runtime.enable_compilation_cache()
    p = plant.build_plant()
    cfg = rollout.SimConfig(duration=args.duration)
    device = jax.devices()[0]
    print(
        f"device: {device.device_kind} ({device.platform}) x{len(jax.devices())}, "
        f"jax {jax.__version__}, mujoco {mujoco.__version__}",
        file=sys.stderr,
    )
    rows = []
    for n in args.batch:
        row = time_batch(p, cfg, n, args.repeats)
        rows.append(row)
        print(
            f"batch {n:>7}: compile {row['compile_s']:7.2f} s  run {row['run_s']:8.4f} s  "
            f"{row['steps_per_s']:12.4g} steps/s  {row['reaches_per_s']:10.4g} reaches/s",
            file=sys.stderr,
            flush=True,
        )
    result = {
        "device": device.device_kind,
        "platform": device.platform,
        "devices": len(jax.devices()),
        "host": platform.node(),
        "versions": {
            "jax": jax.__version__,
            "jaxlib": jax.lib.__version__,
            "mujoco": mujoco.__version__,
            "numpy": np.__version__,
        },
        "duration_s": args.duration,
        "rows": rows,
        "date": time.strftime("%Y-%m-%d"),
    }
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
    print(f"\n{'batch':>8} {'compile_s':>10} {'run_s':>10} {'steps/s':>12} {'reaches/s':>11}")
    for r in rows:
        print(
            f"{r['batch']:>8} {r['compile_s']:>10.2f} {r['run_s']:>10.4f} "
            f"{r['steps_per_s']:>12.4g} {r['reaches_per_s']:>11.4g}"
        )


if __name__ == "__main__":
    main()

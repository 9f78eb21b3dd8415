"""What compiling the sweep's program costs, phase by phase, and where its code comes from.

    python benchmarks/compile_breakdown.py [--batch 128] [--duration 2.0] [--out FILE.json]

For the one program ``absynth sweep`` compiles (the batch engine's "sweep"
program of the quickstart's axes, at ``--batch`` lanes, no persistent cache;
``--record`` for the program that records traces, ``--remat`` with the
rematerialisation reverse mode needs):

phases   seconds spent tracing the Python into a jaxpr, lowering it to StableHLO,
         and in XLA's compiler (optimisation and code generation), with the
         options the engine compiles with (``jaxenv.compiler_options``), or
         ``--xla-defaults`` without them, and ``--xla-option NAME=VALUE`` added;
source   the lowered program's operations counted by where they come from: the
         innermost absynth module on their call stack and, inside MJX, the
         MJX stage (``smooth.py`` is kinematics, com, inertia, factorisation,
         bias forces). The program is one scan: each operation is compiled once,
         however many steps it runs.

Prints a table and writes ``--out`` (default
``benchmarks/results/compile_breakdown-<device>.json``).
"""

import argparse
import collections
import dataclasses
import json
import os
import re
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OPERATION = re.compile(r"(= |^\s*)(stablehlo|chlo|mhlo)\.")
LOCATION_DEF = re.compile(r"^#(loc\d+) = loc\((.*)\)$", re.M)


def sources(text: str) -> collections.Counter:
    """Operations of a lowered module (``as_text(debug_info=True)``) by their source."""
    defs = dict(LOCATION_DEF.findall(text))

    def chain(ref, depth=0):
        d = defs.get(ref, "")
        files = [f for f, _ in re.findall(r'"([^"]+\.py)":(\d+)', d)]
        for r in re.findall(r"#(loc\d+)", d):
            if depth < 30:
                files += chain(r, depth + 1)
        return files

    memo, counts = {}, collections.Counter()
    for line in text.splitlines():
        if not OPERATION.search(line):
            continue
        found = re.search(r"loc\(#(loc\d+)\)", line)
        ref = found.group(1) if found else None
        if ref not in memo:
            files = [re.sub(r".*/(absynth|mujoco)/", r"\1/", f) for f in chain(ref)] if ref else []
            ours = [f for f in files if f.startswith("absynth/") and not f.endswith("batch.py")]
            mjx = [
                f
                for f in files
                if "mjx/_src" in f and not f.endswith(("math.py", "scan.py", "support.py"))
            ]
            where = ours[0] if ours else "(no location)"
            memo[ref] = where + (f" > MJX {mjx[0].rsplit('/', 1)[-1]}" if mjx else "")
        counts[memo[ref]] += 1
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--batch", type=int, default=128, help="lanes of the compiled batch (default 128)"
    )
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time per reach [s]")
    ap.add_argument(
        "--remat", action="store_true", help="compile with SimConfig.remat (as reverse mode does)"
    )
    ap.add_argument(
        "--record", action="store_true", help="compile with traces recorded (the traced program)"
    )
    ap.add_argument(
        "--xla-defaults", action="store_true", help="compile without absynth's compiler options"
    )
    ap.add_argument(
        "--xla-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an XLA compiler option to add (repeatable), e.g. "
        "xla_gpu_force_compilation_parallelism=16",
    )
    ap.add_argument("--out", type=Path, help="JSON file")
    args = ap.parse_args(argv)
    added = {}
    for item in args.xla_option:
        name, sep, value = item.partition("=")
        if not sep or not name:
            ap.error(f"--xla-option {item!r}: expected NAME=VALUE")
        added[name] = {"true": True, "false": False}.get(
            value.lower(), int(value) if value.isdigit() else value
        )

    import jax
    import numpy as np

    from absynth import jaxenv
    from absynth.sim import batch
    from absynth.sim import plant as plant_lib
    from absynth.study.config import grid, sweep_file

    spec = sweep_file.loads(
        (ROOT / "sweeps" / "quickstart.toml").read_text(), [f"sim.duration={args.duration}"]
    )
    plant = plant_lib.build_plant()
    plan = grid.make_plan(spec, check=lambda subject, offsets: [""] * len(offsets))
    engine = batch.Engine(plant, sweep_file.sim_config(spec), log=None)
    flat = np.arange(args.batch) % plan.n_points
    sc, axes = plan.scenarios(flat, plant, np.zeros(len(flat), bool))
    fargs, _ = engine._args(sc, axes, (), args.batch)
    prog = batch.PROGRAMS["sweep_traced" if args.record else "sweep"]
    cfg = dataclasses.replace(engine.cfg, remat=args.remat, record=prog.record)

    f = batch.vmapped(plant, cfg, axes, lambda out: prog.reduce(out, cfg, plant.dt))
    t0 = time.perf_counter()
    traced = jax.jit(f).trace(*fargs)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    options = {} if args.xla_defaults else dict(jaxenv.compiler_options() or {})
    options.update(added)
    lowered.compile(options or None)
    t3 = time.perf_counter()
    counts = sources(lowered.as_text(debug_info=True))
    total = sum(counts.values())

    device = jax.devices()[0]
    gpu = device.platform == "gpu"
    slug = (
        re.sub(r"[^a-z0-9]+", "-", device.device_kind.lower()).strip("-")
        if gpu
        else f"cpu-{os.cpu_count()}core"
    )
    record = {
        "device": device.device_kind,
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "batch": args.batch,
        "duration_s": args.duration,
        "remat": args.remat,
        "record": args.record,
        "compiler_options": options,
        "phases_s": {"trace": t1 - t0, "lower": t2 - t1, "xla_compile": t3 - t2},
        "operations": total,
        "operations_by_source": dict(counts.most_common()),
    }
    path = args.out or ROOT / "benchmarks" / "results" / f"compile_breakdown-{slug}.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(
        f"{device.device_kind}: trace {t1 - t0:.1f} s, lower {t2 - t1:.1f} s, XLA {t3 - t2:.1f} s"
    )
    print(f"{total} operations in the lowered program:")
    for where, n in counts.most_common(12):
        print(f"  {n:6d} {100 * n / total:5.1f} %  {where}")
    print(f"written: {path}")


if __name__ == "__main__":
    main()

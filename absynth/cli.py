"""absynth's command line.

absynth simulate [--k K] [--eps E] [--C "0,0.75,0,1"] [--target x,y,z]
                 [--subject healthy|patient] [--seed S] [--duration T] [--json]
"""

import argparse
import json
import sys
import time

import numpy as np

from absynth import subject as subj

CONSTRAINT_HELP = (
    "constraint matrix C (l x 4), entries by ',' and rows by ';', joints in the seed's "
    "order q1 abduction, q2 internal rotation, q3 flexion, q4 elbow. "
    'Default: the seed\'s identified natural coupling "0,0.75,0,1" '
    '(0.75 qdot2 + qdot4 = 0); the seed\'s modified one is "0,1,0,3".'
)


class UsageError(ValueError):
    """A flag's value is not allowed; the message names the flag."""


def parse_matrix(text: str, flag: str = "--C") -> np.ndarray:
    """Rows separated by ';', entries by ','. Checks shape (l x 4, 1 <= l < 4) and rank."""
    try:
        rows = [[float(v) for v in row.split(",")] for row in text.split(";") if row.strip()]
    except ValueError:
        raise UsageError(f'{flag} {text!r}: entries must be numbers, e.g. "0,0.75,0,1"') from None
    if not rows or any(len(r) != 4 for r in rows):
        raise UsageError(
            f"{flag} {text!r}: each row needs 4 entries (one per joint q1..q4), rows by ';'"
        )
    C = np.array(rows)
    if not 1 <= C.shape[0] < 4:
        raise UsageError(f"{flag} {text!r}: C needs 1 to 3 rows (l < n = 4), got {C.shape[0]}")
    if not np.all(np.isfinite(C)):
        raise UsageError(f"{flag} {text!r}: entries must be finite")
    if np.linalg.matrix_rank(C) < C.shape[0]:
        raise UsageError(
            f"{flag} {text!r}: C must have full row rank (rows independent, none zero)"
        )
    return C


def parse_vector(text: str, flag: str, n: int = 3) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected {n} numbers separated by ','") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise UsageError(f"{flag} {text!r}: expected {n} finite numbers separated by ','")
    return v


def _check_range(value, flag, low=None, high=None, allowed=""):
    if (
        not np.isfinite(value)
        or (low is not None and value < low)
        or (high is not None and value > high)
    ):
        raise UsageError(f"{flag} {value:g}: must be {allowed}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="absynth",
        description="Differentiable batch simulation of the ABLE exoskeleton's "
        "constraint-field controller (Crocher, Sahbani & Morel) on a reaching subject.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser(
        "simulate",
        help="simulate one reach and its transparent-mode reference; print its metrics",
        description="Simulate one pointing of the chosen subject in ABLE under the "
        "constraint field tau_c = -k [P qdot - eps alpha (I - P) qdot], and the "
        "transparent-mode (k = 0) reach of the same subject, target and noise seed that "
        "hand_path_dev_* is measured against. Defaults are the seed's protocol: healthy "
        "subject, the seed's start point and target, k = 0 (transparent).",
        epilog="Examples:\n"
        "  absynth simulate                             # transparent mode\n"
        '  absynth simulate --k 1 --C "0,0.75,0,1"       # seed mode 2\n'
        '  absynth simulate --k 0.4 --eps 0.8 --C "0,1,0,3" --json   # seed mode 4',
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sim.add_argument(
        "--k",
        type=float,
        default=0.0,
        help="field gain k [N m s/rad], >= 0 (default 0: transparent)",
    )
    sim.add_argument(
        "--eps",
        type=float,
        default=0.0,
        help="non-dissipative share eps in [0, 1] (default 0: purely dissipative)",
    )
    sim.add_argument("--C", default="0,0.75,0,1", help=CONSTRAINT_HELP)
    sim.add_argument(
        "--target",
        default=",".join(f"{v:g}" for v in subj.SEED_TARGET),
        help="target relative to the start point, x forward, y left, z up [m] "
        "(default: the seed's, 0.1,0.3,-0.2)",
    )
    sim.add_argument(
        "--subject",
        choices=sorted(subj.PRESETS),
        default="healthy",
        help="subject preset (default healthy)",
    )
    sim.add_argument("--seed", type=int, default=0, help="noise seed, >= 0 (default 0)")
    sim.add_argument(
        "--duration",
        type=float,
        default=2.0,
        help="simulated time per reach [s] (default 2.0; multiple of 0.01)",
    )
    sim.add_argument(
        "--json", action="store_true", help="print the metrics as one JSON object on the last line"
    )
    sim.set_defaults(run=cmd_simulate)
    return parser


def cmd_simulate(args) -> int:
    C = parse_matrix(args.C)
    target = parse_vector(args.target, "--target")
    _check_range(args.k, "--k", low=0.0, allowed="a gain >= 0 N m s/rad")
    _check_range(args.eps, "--eps", 0.0, 1.0, allowed="in [0, 1]")
    _check_range(args.duration, "--duration", low=0.01, high=60.0, allowed="in [0.01, 60] s")
    if not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed {args.seed}: must be in [0, 2^32)")
    if C.shape[0] > 1:
        print(
            f"note: {C.shape[0]} constraints on 4 joints exceed the pointing task's one "
            "redundant direction (n - m = 1): the field will also resist hand motion.",
            file=sys.stderr,
        )

    import jax

    from absynth import metrics, plant, rollout, runtime

    runtime.enable_compilation_cache()
    p = plant.build_plant()
    cfg = rollout.SimConfig(duration=args.duration)
    try:
        cfg.steps(p.dt)
    except ValueError as e:
        raise UsageError(f"--duration {args.duration:g}: {e}") from None

    def simulate(sc):
        out = rollout.rollout(p, cfg, sc)
        return out

    run = jax.jit(simulate)
    preset = subj.PRESETS[args.subject]()
    controlled = rollout.make_scenario(
        p, k=args.k, eps=args.eps, C=C, subject=preset, target=target, seed=args.seed
    )
    transparent = controlled._replace(field=controlled.field._replace(k=controlled.field.k * 0))

    t0 = time.perf_counter()
    print(
        f"compiling and running the reach on {runtime.device_summary()} "
        "(compilation is cached for later runs)...",
        file=sys.stderr,
    )
    ref = jax.block_until_ready(run(transparent))
    t1 = time.perf_counter()
    out = jax.block_until_ready(run(controlled))
    t2 = time.perf_counter()
    ref_metrics = metrics.reach_metrics(ref, ref.hand, cfg, p.dt)
    out_metrics = metrics.reach_metrics(out, ref.hand, cfg, p.dt)
    print(
        f"transparent reach {t1 - t0:.1f} s (with compilation), controlled reach {t2 - t1:.2f} s",
        file=sys.stderr,
    )

    values = {name: _plain(out_metrics[name]) for name in metrics.METRIC_NAMES}
    if args.json:
        print(json.dumps(values))
        return 0
    print(f"subject {args.subject}, target {target.tolist()} m from the start, seed {args.seed}")
    print(f"controller: k = {args.k:g} N m s/rad, eps = {args.eps:g}, C = {C.tolist()}")
    print(f"\n{'metric':<22}{'transparent':>14}{'controlled':>14}  unit")
    for name, meta in metrics.METRICS.items():
        print(f"{name:<22}{_fmt(ref_metrics[name]):>14}{_fmt(out_metrics[name]):>14}  {meta.unit}")
    return 0


def _plain(x):
    x = np.asarray(x)
    if x.dtype == bool:
        return bool(x)
    if np.issubdtype(x.dtype, np.integer):
        return int(x)
    return float(x)


def _fmt(x):
    v = _plain(x)
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UsageError as e:
        parser.exit(2, f"absynth {args.command}: error: {e}\n")


if __name__ == "__main__":
    sys.exit(main())

"""absynth's command line.

absynth sweep CONFIG [--out DIR] [--set KEY=VALUE ...] [--dry-run]
absynth sweep --resume DIR [CONFIG]
absynth tune CONFIG [--out DIR] [--set KEY=VALUE ...]
absynth report DIR [--landscape SWEEP_DIR] [--no-render]
absynth paper [--out DIR] [--subject healthy|patient] [--set KEY=VALUE ...]
absynth bench [-- BENCHMARK ARGS]
absynth simulate [--k K] [--eps E] [--C "0,0.75,0,1"] [--target x,y,z]
                 [--subject healthy|patient] [--seed S] [--duration T] [--json]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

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


def _check_param(value, flag, param):
    """A flag's number against the schema's range for that parameter."""
    low_ok = value > param.low if param.open_low else value >= param.low
    if not (np.isfinite(value) and low_ok and value <= param.high):
        raise UsageError(f"{flag} {value:g}: must be {param.allowed()}")


class _Parser(argparse.ArgumentParser):
    """Bad flags get one line that names them and points to --help (exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="absynth",
        description="Differentiable batch simulation of the ABLE exoskeleton's "
        "constraint-field controller (Crocher, Sahbani & Morel) on a reaching subject.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _simulate_parser(sub)
    _sweep_parser(sub)
    _tune_parser(sub)
    _report_parser(sub)
    _paper_parser(sub)
    _bench_parser(sub)
    return parser


def _simulate_parser(sub):
    from absynth.sim import subject as subj
    from absynth.sim.rollout import FIELD_DEFAULTS, SimConfig
    from absynth.study.schema import SCHEMA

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
    k, eps = SCHEMA["controller"]["k"], SCHEMA["controller"]["eps"]
    sim.add_argument(
        "--k",
        type=float,
        default=FIELD_DEFAULTS.k,
        help=f"field gain k, {k.allowed()} (default {FIELD_DEFAULTS.k:g}: transparent)",
    )
    sim.add_argument(
        "--eps",
        type=float,
        default=FIELD_DEFAULTS.eps,
        help=f"non-dissipative share eps, {eps.allowed()} (default {FIELD_DEFAULTS.eps:g}: "
        "purely dissipative)",
    )
    sim.add_argument(
        "--C",
        default=";".join(",".join(f"{v:g}" for v in row) for row in FIELD_DEFAULTS.C),
        help=CONSTRAINT_HELP,
    )
    sim.add_argument(
        "--target",
        default=",".join(f"{v:g}" for v in subj.PAPER_TARGET),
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
        default=SimConfig.duration,
        help=f"simulated time per reach [s] (default {SimConfig.duration:g}; a whole number "
        "of 100 Hz samples)",
    )
    sim.add_argument(
        "--json", action="store_true", help="print the metrics as one JSON object on the last line"
    )
    sim.set_defaults(run=cmd_simulate)


def _sweep_parser(sub):
    sw = sub.add_parser(
        "sweep",
        help="run a parameter study from a TOML file into a labelled dataset",
        description="Expand a sweep file (axes of k, eps, C, subject and plant parameters, "
        "targets, repetitions) into rollouts, run them in compiled chunks sharded over all "
        "devices, and write DIR/metrics.nc (xarray, netCDF): one dimension per axis plus "
        "target and rep, one variable per metric with its units. Each finished chunk is "
        "saved at once, so a killed sweep resumes where it stopped (--resume DIR).",
        epilog="Examples:\n"
        "  absynth sweep sweeps/quickstart.toml\n"
        "  absynth sweep sweeps/quickstart.toml --set controller.k=[0.5,1.0] --dry-run\n"
        "  absynth sweep sweeps/workspace_k_eps.toml --out results/ws\n"
        "  absynth sweep --resume results/ws\n\n"
        "Values: a scalar is fixed, a list is an axis, and so are { linspace = [a, b, n] },\n"
        "{ logspace = [a, b, n] } and { random = { n = N, low = a, high = b } }. See\n"
        "sweeps/README.md for every key, its unit and its range.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sw.add_argument("config", nargs="?", help="sweep TOML file (optional with --resume)")
    _add_out_and_set(
        sw,
        "results/<run.name>-<timestamp>",
        "override a key, value in TOML syntax (repeatable), e.g. "
        "--set controller.k=[0.5,1.0] --set subject.preset=patient",
    )
    sw.add_argument(
        "--dry-run",
        action="store_true",
        help="print the expanded plan (axes, rollouts, chunks, memory) and exit",
    )
    sw.add_argument(
        "--resume",
        metavar="DIR",
        help="finish an interrupted run: only its missing chunks are simulated",
    )
    dist = sw.add_argument_group(
        "several hosts (jax.distributed)",
        "Run the same command on every host, each with its --process-id; the batch axis is "
        "sharded over the devices of all hosts and process 0 writes DIR.",
    )
    dist.add_argument(
        "--coordinator", metavar="HOST:PORT", help="address of process 0 (enables jax.distributed)"
    )
    dist.add_argument("--num-processes", type=int, metavar="N", help="number of processes")
    dist.add_argument("--process-id", type=int, metavar="I", help="this process, 0..N-1")
    sw.set_defaults(run=cmd_sweep)


def _tune_parser(sub):
    tn = sub.add_parser(
        "tune",
        help="find gains by following gradients of the simulation itself",
        description="Minimise hand-path deviation, dissipated energy and a constraint (or "
        "coordination) penalty, averaged over the config's subjects, targets and seeds, by "
        "projected Adam on gradients taken through the MJX rollout (forward mode for few free "
        "parameters, reverse mode beyond). The config is a sweep file whose [controller] "
        "holds the start values and whose [tune] section names the free ones, their bounds, "
        "the steps and the loss weights. Writes DIR/tune_log.csv (every term, every "
        "parameter, per step), DIR/tuned.toml (a fragment a sweep can include) and "
        "DIR/holdout.json (start and tuned parameters on held-out seeds and targets).",
        epilog="Examples:\n"
        "  absynth tune sweeps/tune_gains.toml\n"
        "  absynth tune sweeps/tune_gains.toml --set tune.steps=5 --out results/tune-smoke\n"
        "  absynth tune sweeps/design_patient_C.toml\n\n"
        "[tune] keys: free (controller.k, .eps, .C, .alpha_max), bounds, steps, learning_rate,\n"
        "schedule (constant, cosine, exponential), gradient (auto, forward, reverse), resample,\n"
        "loss = { hand_path [1/m^2], energy [1/J], constraint, residual_target, coordination,\n"
        "coordination_reference }, holdout = { repetitions, seed, points }. See sweeps/README.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    tn.add_argument("config", help="tuning TOML file (a sweep file with a [tune] section)")
    _add_out_and_set(
        tn,
        "results/<run.name>-<timestamp>",
        "override a key, value in TOML syntax, e.g. --set tune.steps=5",
    )
    tn.set_defaults(run=cmd_tune)


def _report_parser(sub):
    rp = sub.add_parser(
        "report",
        help="draw a run's figures and write DIR/report/index.html",
        description="Figures of any sweep, tune or paper run directory, written to "
        "DIR/report/ as PNG (and SVG where vector output fits) with a static index.html that "
        "shows them with captions and a summary table. From metrics.nc: k x eps maps of every "
        "metric faceted by C, workspace maps, the trade-off with its Pareto front, spreads "
        "over seeds; from traces.nc: the seed's Figs. 4-10 (joint-speed coordination maps, "
        "cuff forces and power, wrist speed, wrist paths) and a rendered filmstrip where MuJoCo "
        "renders offscreen; from tune_log.csv: the loss and its terms per step, and the gains' "
        "path. Headless.",
        epilog="The filmstrip needs an offscreen renderer: MUJOCO_GL=egl (a GPU driver) or\n"
        "MUJOCO_GL=osmesa (Debian: apt install libosmesa6). absynth picks one it can find\n"
        "when MUJOCO_GL is unset; without one the report says so and goes on.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rp.add_argument("run_dir", metavar="DIR", help="a run directory (sweep, tune or paper)")
    rp.add_argument(
        "--landscape",
        metavar="SWEEP_DIR",
        help="a k x eps sweep over which to draw a tune run's path",
    )
    rp.add_argument("--no-render", action="store_true", help="skip the rendered filmstrip")
    rp.set_defaults(run=cmd_report)


def _paper_parser(sub):
    from absynth.sim import subject as subj

    pp = sub.add_parser(
        "paper",
        help="the seed's experiment in silico, with its claims checked",
        description="Run the seed's protocol (section III-B) with 8 pointings per mode, all modes "
        "with the same 8 noise seeds: mode 1 transparent, whose joint velocities identify the "
        "subject's coupling (pairwise regressions, the most linear pair kept; and PCA); mode 2 "
        "the identified coupling imposed (k = 1 N m s/rad, eps = 0), mode 2b the PCA one; "
        "mode 3 C = [0 1 0 3] (k = 1, eps = 0); mode 4 the same C with k = 0.4, eps = 0.8. "
        "With --subject patient, modes 3 and 4 impose the healthy coupling [0 0.75 0 1] "
        "instead (the seed's future work). Writes a run directory (metrics.nc with mode and "
        "rep dimensions, traces.nc of every pointing, identification.json), claims.md (each "
        "claim of the seed's section III-C beside the simulated numbers, a verdict computed "
        "from them, the test used) and the report with the seed's Figs. 4-10 regenerated.",
        epilog="Examples:\n  absynth paper\n  absynth paper --subject patient\n"
        "  absynth paper --set subject.synergy_stiffness=4 --out results/paper-stiff",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pp.add_argument(
        "--subject",
        choices=sorted(subj.PRESETS),
        default="healthy",
        help="subject preset (default healthy)",
    )
    _add_out_and_set(
        pp,
        "results/paper-<subject>-<timestamp>",
        "override a subject., plant., sim. or run. key (TOML value), e.g. --set run.repetitions=4",
    )
    pp.add_argument("--no-report", action="store_true", help="skip the figures")
    pp.set_defaults(run=cmd_paper)


def _bench_parser(sub):
    bn = sub.add_parser(
        "bench",
        help="the throughput benchmark (benchmarks/throughput.py; a source checkout)",
        description="Run benchmarks/throughput.py: the compiled chunk function of absynth sweep "
        "per batch size, the MuJoCo C + numpy baseline on all host cores, and the cost of the "
        "tuning gradients. Arguments after 'bench' go to the script (absynth bench -- --help).",
        add_help=False,
    )
    bn.add_argument("args", nargs=argparse.REMAINDER)
    bn.set_defaults(run=cmd_bench)


def _add_out_and_set(p, default_out, set_help):
    """The run directory and --set overrides, shared by the commands that start a run."""
    p.add_argument(
        "--out",
        help=f"run directory (default {default_out}); must be missing or empty",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=set_help)


def _run_dir(out, name):
    """``--out``, or results/<name>-<timestamp>."""
    return Path(out or f"results/{name}-{time.strftime('%Y%m%d-%H%M%S')}")


def cmd_simulate(args) -> int:
    from absynth.study.schema import SCHEMA

    C = parse_matrix(args.C)
    target = parse_vector(args.target, "--target")
    _check_param(args.k, "--k", SCHEMA["controller"]["k"])
    _check_param(args.eps, "--eps", SCHEMA["controller"]["eps"])
    _check_param(args.duration, "--duration", SCHEMA["sim"]["duration"])
    _check_param(args.seed, "--seed", SCHEMA["run"]["seed"])
    if C.shape[0] > 1:
        print(
            f"note: {C.shape[0]} constraints on 4 joints exceed the pointing task's one "
            "redundant direction (n - m = 1): the field will also resist hand motion.",
            file=sys.stderr,
        )

    from absynth import jaxenv
    from absynth.sim import metrics
    from absynth.sim.plant import DEFAULT_DT
    from absynth.sim.rollout import SimConfig
    from absynth.study import single

    try:
        SimConfig(duration=args.duration).steps(DEFAULT_DT)
    except ValueError as e:
        raise UsageError(f"--duration {args.duration:g}: {e}") from None
    jaxenv.enable_compilation_cache()
    print(
        f"compiling and running the reach on {jaxenv.device_summary()} "
        "(compilation is cached for later runs)...",
        file=sys.stderr,
    )
    ref_metrics, out_metrics, seconds = single.simulate(
        args.subject,
        k=args.k,
        eps=args.eps,
        C=C,
        target=target,
        seed=args.seed,
        duration=args.duration,
    )
    print(f"both reaches in {seconds:.1f} s (compiling included)", file=sys.stderr)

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


def cmd_sweep(args) -> int:
    from absynth.study import config as config_lib

    if args.resume:
        run_dir = Path(args.resume)
        stored = run_dir / "config.toml"
        if not stored.is_file():
            raise UsageError(f"--resume {run_dir}: not a run directory (no config.toml)")
        if args.set:
            raise UsageError(
                "--set cannot be used with --resume: a run resumes with its own config"
            )
        spec = _load_spec(stored, ())
        if args.config:
            given = _load_spec(args.config, ())
            if given.config_hash() != spec.config_hash():
                raise UsageError(
                    f"{args.config} differs from the config of {run_dir}; "
                    "a run is resumed only with its own config"
                )
    else:
        if not args.config:
            raise UsageError("give a sweep CONFIG file, or --resume DIR")
        spec = _load_spec(args.config, args.set)
        run_dir = _run_dir(args.out, spec.name)

    from absynth import jaxenv
    from absynth.store import rundir
    from absynth.study import sweep

    if args.coordinator:
        if args.num_processes is None or args.process_id is None:
            raise UsageError("--coordinator needs --num-processes and --process-id")
        if not 0 <= args.process_id < args.num_processes:
            raise UsageError(
                f"--process-id {args.process_id}: must be in [0, {args.num_processes})"
            )
        jaxenv.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    jaxenv.enable_compilation_cache()
    try:
        sweep.run(spec, run_dir, resume=bool(args.resume), dry_run=args.dry_run)
    except (config_lib.ConfigError, FileExistsError, FileNotFoundError, rundir.RunLocked) as e:
        raise UsageError(str(e)) from None
    return 0


def cmd_tune(args) -> int:
    from absynth.study import config as config_lib

    spec = _load_spec(args.config, args.set)
    if spec.tune is None:
        raise UsageError(
            f"{args.config}: no [tune] section; say what is free, e.g. "
            '[tune] free = ["controller.k", "controller.eps"]'
        )
    run_dir = _run_dir(args.out, spec.name)
    from absynth import jaxenv
    from absynth.study import tune

    jaxenv.enable_compilation_cache()
    try:
        tune.run(spec, run_dir)
    except (config_lib.ConfigError, FileExistsError) as e:
        raise UsageError(str(e)) from None
    return 0


def cmd_report(args) -> int:
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    from absynth.report import page

    try:
        if args.landscape:
            from absynth.study import config as config_lib
            from absynth.study import tune

            try:
                tune.write_landscape(run_dir, Path(args.landscape))
            except config_lib.ConfigError as e:
                raise UsageError(str(e)) from None
        index = page.write(run_dir, render=not args.no_render)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    print(f"report: {index}")
    return 0


def choose_gl_backend():
    """Set MUJOCO_GL to an offscreen backend whose library is here, unless the user chose."""
    import ctypes.util
    import os

    if "MUJOCO_GL" in os.environ:
        return
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return


def cmd_paper(args) -> int:
    from absynth.study import config as config_lib

    run_dir = _run_dir(args.out, f"paper-{args.subject}")
    from absynth import jaxenv
    from absynth.study import paper

    jaxenv.enable_compilation_cache()
    try:
        paper.run(args.subject, run_dir, args.set)
    except (config_lib.ConfigError, FileExistsError) as e:
        raise UsageError(str(e)) from None
    if not args.no_report:
        from absynth.report import page

        print(f"report: {page.write(run_dir)}", file=sys.stderr)
    return 0


def cmd_bench(args) -> int:
    import runpy

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "throughput.py"
    if not script.is_file():
        raise UsageError(
            f"{script}: not found; absynth bench needs a source checkout (pip install -e .)"
        )
    rest = [a for a in args.args if a != "--"]
    sys.argv = [str(script), *rest]
    runpy.run_path(str(script), run_name="__main__")
    return 0


def _load_spec(path, overrides):
    from absynth.study import config as config_lib

    try:
        return config_lib.load(path, overrides)
    except config_lib.ConfigError as e:
        raise UsageError(str(e)) from None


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
    argv = sys.argv[1:] if argv is None else list(argv)
    renders = argv[:1] in (["report"], ["paper"]) and not {"--no-render", "--no-report"} & set(argv)
    if renders:
        choose_gl_backend()  # before anything imports MuJoCo: it picks its GL backend then
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UsageError as e:
        parser.exit(2, f"absynth {args.command}: error: {e}\n")


if __name__ == "__main__":
    sys.exit(main())

"""Global sensitivity over a population's ranges: ``absynth sensitivity --method sobol|morris``.

The factors are the config's ``subject.population``: every ``vary`` key over its
range (uniform, or normal and clipped to the parameter's allowed range), and
stature and body mass over the 2.5-97.5 % range of the population's ANSUR II
distribution (uniform: SALib's factors are independent, so their correlation
is not kept; sex is categorical and stays the preset's). SALib (Herman & Usher
2017) draws the sample (Saltelli's scheme for Sobol' indices, Morris'
trajectories) and computes the indices with bootstrap confidence intervals; the
sample runs as an ordinary sweep (one zipped axis of the factors, every target
and seed of the config), chunked and resumable in ``DIR/samples``. An outcome
is a sample's mean over targets and seeds.

``[sensitivity] samples`` is SALib's base sample size N (Sobol': N (D + 2)
rollouts per target and seed; Morris: N trajectories, N (D + 1)); ``--set
sensitivity.samples=8`` shrinks it for a quick look.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

from absynth.sim import subject as subj
from absynth.store import datasets, rundir
from absynth.study.commands import sweep
from absynth.study.config import population, sweep_file
from absynth.study.config.schema import ConfigError

METHODS = ("sobol", "morris")
RESAMPLES = 200  # bootstrap resamples of every index's interval
CONFIDENCE = 0.95
ANTHRO_QUANTILES = (0.025, 0.975)


def factors(raw_population: dict, subject_table: dict) -> dict:
    """SALib's problem from a population table: names, bounds, distributions."""
    pop = population.parse(raw_population, subject_table)
    big = population.sample(dict(pop, n=4000, vary={}))
    names, bounds, dists = [], [], []
    for key in ("height", "mass"):
        if key in pop["vary"]:
            continue
        lo, hi = np.quantile(big[f"subject.{key}"], ANTHRO_QUANTILES)
        names.append(key), bounds.append([float(lo), float(hi)]), dists.append("unif")
    vectors = [k for k, r in pop["vary"].items() if r[0] == "vector"]
    if vectors:
        raise ConfigError(
            f"subject.population.vary.{vectors[0]}: a vector range; the global methods take "
            "scalar factors only (vary a scalar, or run it as a sweep axis)"
        )
    for key, (kind, a, b) in sorted(pop["vary"].items()):
        names.append(key)
        bounds.append([a, b] if kind == "uniform" else [a, max(b, 1e-12)])
        dists.append("unif" if kind == "uniform" else "norm")
    return {"num_vars": len(names), "names": names, "bounds": bounds, "dists": dists}


def draw(problem, method, n, seed, levels=4):
    """The SALib sample (rows: points, columns: factors), clipped to each range."""
    from SALib.sample import morris as morris_sample
    from SALib.sample import sobol as sobol_sample

    if method == "sobol":
        X = sobol_sample.sample(problem, n, calc_second_order=False, seed=seed)
    else:
        X = morris_sample.sample(problem, n, num_levels=levels, seed=seed)
    for j, name in enumerate(problem["names"]):
        info = subj.SUBJECT_INFO.get(name)
        if info is not None:
            X[:, j] = np.clip(X[:, j], info.low, info.high)
    return X


def indices(problem, X, Y, method, seed, levels=4) -> dict:
    """``{index name: (n_factors,) array}`` of one outcome ``Y`` (one value per row of X)."""
    from SALib.analyze import morris as morris_analyze
    from SALib.analyze import sobol as sobol_analyze

    if method == "sobol":
        r = sobol_analyze.analyze(
            problem,
            Y,
            calc_second_order=False,
            num_resamples=RESAMPLES,
            conf_level=CONFIDENCE,
            seed=seed,
        )
        return {k: np.asarray(r[k], float) for k in ("S1", "S1_conf", "ST", "ST_conf")}
    r = morris_analyze.analyze(
        problem, X, Y, num_resamples=RESAMPLES, conf_level=CONFIDENCE, num_levels=levels, seed=seed
    )
    return {k: np.asarray(r[k], float) for k in ("mu", "mu_star", "mu_star_conf", "sigma")}


def global_indices(problem, evaluate, method, n, seed, levels=4):
    """The one path: draw, evaluate (``X -> {output: (rows,)}``), analyse each output."""
    X = draw(problem, method, n, seed, levels)
    Y = evaluate(X)
    return X, Y, {o: indices(problem, X, y, method, seed, levels) for o, y in Y.items()}


def sweep_config(raw: dict, problem, X) -> dict:
    """The sample as a sweep: the population removed, one zipped axis of the factors."""
    cfg = json.loads(json.dumps(raw))
    cfg.get("subject", {}).pop("population", None)
    cfg.pop("sensitivity", None)
    cfg.setdefault("subject", {})
    keys = []
    for j, name in enumerate(problem["names"]):
        cfg["subject"][name] = X[:, j].tolist()
        keys.append(f"subject.{name}")
    if len(keys) > 1:
        cfg["zip"] = cfg.get("zip", []) + [{"keys": keys}]
    cfg.setdefault("run", {})["name"] = cfg.get("run", {}).get("name", "sensitivity") + "_samples"
    return cfg


def run(raw, spec, run_dir, outputs, method, samples, stream=None) -> Path:
    """Sample, run the sweep, analyse; writes ``DIR/<method>.nc`` and ``DIR/samples``."""
    stream = sys.stderr if stream is None else stream
    if method not in METHODS:
        raise ConfigError(f"--method {method}: one of local, {', '.join(METHODS)}")
    subject_table = raw.get("subject", {})
    if "population" not in subject_table:
        raise ConfigError(
            f"--method {method}: the config has no subject.population; its vary ranges "
            "(and its anthropometry) are the factors a global method samples"
        )
    settings = sweep_file.sensitivity_settings(raw)
    n = samples or settings["samples"]
    seed = settings["seed"] if settings["seed"] is not None else spec.run["seed"]
    problem = factors(subject_table["population"], subject_table)
    run_dir = Path(run_dir)
    resume = (run_dir / "samples" / "manifest.json").is_file()
    manifest = rundir.start(
        run_dir,
        "sensitivity",
        **spec.identity(),
        config=raw,
        resumable=True,
        resume=resume,
    )
    t0 = time.perf_counter()

    def evaluate(X):
        cfg = sweep_config(raw, problem, X)
        sample_spec = sweep_file.resolve(cfg)
        print(
            f"{method}: {len(X)} samples of {problem['num_vars']} factors "
            f"({', '.join(problem['names'])}), as a sweep in {run_dir / 'samples'}",
            file=stream,
        )
        path = sweep.run(sample_spec, run_dir / "samples", resume=resume, stream=stream)
        flagged.update(flag_counts(path))
        return outcomes(path, outputs)

    flagged = {}
    X, Y, result = global_indices(problem, evaluate, method, n, seed, settings["levels"])
    attrs = {"samples": len(X), "base_n": n, "seed": seed}
    attrs |= {f"{k}_rollouts": v for k, v in flagged.items()}
    ds = dataset(result, problem, outputs, method, attrs)
    rundir.atomic_write_bytes(run_dir / f"{method}.nc", datasets.to_netcdf(ds))
    manifest.update(
        status="complete",
        method=method,
        factors=problem,
        samples=len(X),
        outputs=list(outputs),
        flagged=flagged,
        timings={"wall_s": time.perf_counter() - t0},
    )
    rundir.write_manifest(run_dir, manifest)
    print(summary(ds, method, run_dir), file=stream)
    return run_dir


def flag_counts(metrics_path) -> dict:
    """``{"unstable": n, "unfinished": n}``: the sampled rollouts flagged (they stay in
    the indices, which need every sample)."""
    import xarray as xr

    with xr.open_dataset(metrics_path, engine=datasets.NETCDF_ENGINE) as ds:
        return {f: int(ds[f].values.sum()) for f in ("unstable", "unfinished") if f in ds}


def outcomes(metrics_path, outputs) -> dict:
    """``{output: (samples,)}``: each sample's mean over targets and seeds."""
    import xarray as xr

    with xr.open_dataset(metrics_path, engine=datasets.NETCDF_ENGINE) as ds:
        ds = ds.load()
    pooled = [d for d in ("target", "rep") if d in ds.dims]
    # A rollout's transparent reference diverging leaves its metrics NaN as surely as
    # the rollout itself diverging; SALib then returns indices of 0, not an error.
    for flag, what in (("diverged", "rollouts"), ("reference_diverged", "transparent references")):
        bad = int(ds[flag].values.sum()) if flag in ds else 0
        if bad:
            raise ConfigError(
                f"{bad} of the sampled {what} diverged ({metrics_path}): the indices need "
                "every sample; narrow the ranges"
            )
    out = {}
    for o in outputs:
        v = ds["cuff_force_upper"] + ds["cuff_force_wrist"] if o == "cuff_force" else ds[o]
        out[o] = np.asarray(v.mean(pooled, skipna=False).values, float).ravel()
        missing = int(np.isnan(out[o]).sum())
        if missing:
            raise ConfigError(
                f"{o}: {missing} samples have no value ({metrics_path}); the indices need "
                "every sample"
            )
    return out


def dataset(result, problem, outputs, method, attrs):
    import xarray as xr

    names = list(result[outputs[0]])
    data = {k: (("output", "parameter"), np.stack([result[o][k] for o in outputs])) for k in names}
    ds = xr.Dataset(
        data,
        coords={
            "output": np.array(outputs),
            "parameter": np.array([f"subject.{n}" for n in problem["names"]]),
            "low": ("parameter", np.array([b[0] for b in problem["bounds"]])),
            "high": ("parameter", np.array([b[1] for b in problem["bounds"]])),
            "distribution": ("parameter", np.array(problem["dists"])),
        },
        attrs={"method": method, "confidence": CONFIDENCE, "bootstrap_resamples": RESAMPLES}
        | attrs,
    )
    for k in names:
        ds[k].attrs["units"] = "-" if method == "sobol" else "output unit"
    return ds


def summary(ds, method, run_dir, top=5) -> str:
    key = "ST" if method == "sobol" else "mu_star"
    flagged = [
        f"{ds.attrs[f'{k}_rollouts']} {k}"
        for k in ("unstable", "unfinished")
        if ds.attrs.get(f"{k}_rollouts")
    ]
    lines = [""]
    if flagged:  # the headline: the indices are of outcomes that include them
        lines.append(
            f"flagged sampled rollouts: {', '.join(flagged)}; the indices below include them"
        )
    lines.append(f"{method}: {ds.attrs['samples']} samples")
    for o in ds["output"].values:
        row = ds[key].sel(output=o).values
        order = np.argsort(-np.nan_to_num(row))[:top]
        parts = ", ".join(f"{ds['parameter'].values[i]} {row[i]:.3g}" for i in order)
        lines.append(f"  {o} ({key}): {parts}")
    lines.append(f"results: {run_dir}/{method}.nc")
    return "\n".join(lines)

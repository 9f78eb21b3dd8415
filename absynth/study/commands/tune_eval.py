"""What a tune run is judged by: held-out reaches, the couplings identified, the loss landscape.

``evaluate_holdout`` runs the start and the tuned gains on reaches the tuning
never saw; ``coordination_report`` identifies the coupling each produces;
``write_landscape`` evaluates the tuning loss over a sweep's (k, eps) grid for
the report to draw the gains' path over.
"""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from absynth.sim import controller, trees
from absynth.sim import subject as subj
from absynth.store import datasets, rundir
from absynth.study.analysis import identify
from absynth.study.commands.tune_problem import FLAGS, TERMS, param_columns
from absynth.study.config import grid, sweep_file, tune_config
from absynth.study.config.schema import ConfigError


def evaluate_holdout(problem, spec, theta0, theta1) -> dict:
    """Loss terms of the start and the tuned parameters on held-out seeds (and targets)."""
    h = spec.tune["holdout"]
    if not h["repetitions"]:
        return {"reaches": 0, "skipped": "tune.holdout.repetitions = 0"}
    effective = json.loads(json.dumps(spec.effective))
    effective.setdefault("run", {}).update(seed=h["seed"], repetitions=h["repetitions"])
    if h["points"] is not None:
        effective["targets"] = {"points": h["points"]}
    population = effective.get("subject", {}).get("population")
    if population is not None:  # held-out subjects: the same population, another seed
        population["seed"] = h["seed"]
    held = sweep_file.resolve(effective)
    plan = grid.make_plan(held, check=problem.check)
    sc, axes = problem.batch(plan)
    refs = problem.references(sc, axes, problem.groups(plan))
    out = {
        "reaches": plan.n_points,
        "seed": h["seed"],
        "targets": plan.targets.tolist(),
        "dropped_targets": plan.dropped,
    }
    if population is not None:
        out["subjects"] = int(plan.shape[plan.dims.index("subject")])
        out["subjects_seed"] = h["seed"]
    alpha = spec.tune["cvar_alpha"]
    for label, theta in (("start", theta0), ("tuned", theta1)):
        theta = {n: jnp.asarray(v, jnp.float32) for n, v in theta.items()}
        total, terms = problem.evaluate(theta, sc, axes, refs)
        per = np.asarray(terms["per_subject"], float)
        out[label] = (
            {"loss": float(total)}
            | {k: float(terms[k]) for k in TERMS}
            | {k: int(terms[k]) for k in FLAGS}
            | {"params": param_columns(theta)}
        )
        if population is not None:
            worst = np.sort(per)[::-1][: max(1, int(np.ceil(alpha * len(per))))]
            out[label] |= {
                "subject_mean_loss": float(per.mean()),
                f"cvar_{alpha:g}": float(worst.mean()),
                "per_subject_loss": per.tolist(),
            }
    if problem.weights["coordination"] or "C" in theta1:
        out["coordination"] = coordination_report(problem, sc, axes, theta1)
    return out


def coordination_report(problem, sc, axes, theta) -> dict:
    """Couplings identified (pairwise regression, PCA) from mean joint-velocity covariances,
    of single reaches (also where the tuning ran a protocol: ``report["reaches"]`` says so)."""
    field = problem._field({n: jnp.asarray(v, jnp.float32) for n, v in theta.items()})
    tuned = controller.field(*(np.asarray(v, float) for v in field))
    ref_name = problem.weights["coordination_reference"]
    off_sc, off_axes = trees.transparent(sc, axes)
    n = trees.batch_size(sc, axes)
    runs = {  # one compiled program: the same in_axes for all three
        "subject_transparent": (off_sc, off_axes),
        "subject_tuned_field": trees.with_field(sc, axes, tuned),
        f"{ref_name}_transparent": (
            off_sc._replace(subject=trees.like(subj.PRESETS[ref_name](), off_axes.subject, n)),
            off_axes,
        ),
    }
    sets = {name: problem.engine.run("covariance", *a)["cov"].mean(0) for name, a in runs.items()}
    report = {"tuned_C": np.asarray(field.C).tolist()}
    if problem.schedule is not None:  # the coupling after a protocol's learning is not run here
        report["reaches"] = (
            "single reaches of each subject before any learning: with a [protocol], the "
            "coupling its trials leave is not identified here (absynth sweep with the "
            "tuned gains runs it)"
        )
    for name, c in sets.items():
        best = identify.most_linear_pair(c)
        pca, unexplained = identify.pca_constraint(c)
        report[name] = {
            "most_linear_pair": best,
            "pca_C": pca.tolist(),
            "pca_unexplained": unexplained,
        }
    return report


def loss_of_metrics(ds, weights):
    """The tuning loss of every point of a sweep's metrics (the coordination term aside)."""
    excess = np.maximum(ds["constraint_residual"] - weights["residual_target"], 0.0)
    return (
        weights["hand_path"] * ds["hand_path_dev_rms"] ** 2
        + weights["energy"] * -ds["energy"]
        + weights["constraint"] * excess**2
    )


def write_landscape(tune_dir: Path, sweep_dir: Path) -> Path:
    """``tune_dir/landscape.nc``: a tune run's loss over a sweep's (k, eps) grid.

    The report draws the gains' path over it. Raises ``ConfigError`` naming what
    is missing when the sweep cannot give that loss.
    """
    import xarray as xr

    tune_dir, sweep_dir = Path(tune_dir), Path(sweep_dir)
    if not (tune_dir / "tune_log.csv").is_file():
        raise ConfigError(f"{tune_dir}: not a tune run (no tune_log.csv)")
    spec = sweep_file.read_with_includes(tune_dir / "config.toml")
    weights = dict(tune_config.LOSS_KEYS, **spec.get("tune", {}).get("loss", {}))
    if weights.get("coordination"):
        raise ConfigError(
            f"--landscape: {tune_dir} weights the coordination term, which needs "
            "covariances a sweep does not keep"
        )
    path = sweep_dir / "metrics.nc"
    if not path.is_file():
        raise ConfigError(f"--landscape {sweep_dir}: no metrics.nc there")
    with xr.open_dataset(path, engine=datasets.NETCDF_ENGINE) as ds:
        ds = ds.load()
    if not {"k", "eps"} <= set(ds.dims):
        raise ConfigError(f"--landscape {sweep_dir}: its metrics have no k x eps grid")
    loss = loss_of_metrics(ds, weights)
    loss = loss.mean([d for d in loss.dims if d not in ("k", "eps")], skipna=True)
    out = xr.Dataset({"loss": loss.transpose("k", "eps")}, attrs={"sweep": str(sweep_dir)})
    rundir.atomic_write_bytes(tune_dir / "landscape.nc", datasets.to_netcdf(out))
    return tune_dir / "landscape.nc"

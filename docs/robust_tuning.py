"""docs/robust_tuning.md: gains tuned for the nominal patient, or for a population of
patients, judged on held-out ones.

    python docs/robust_tuning.py [--out DIR] [--set KEY=VALUE ...]   # writes the page

Tunes k and eps of ``sweeps/tune_population.toml`` twice: once for its nominal
subject (the patient preset alone, the loss its mean), once for its population
(the config as it is: CVaR over its patients). Then evaluates the start and both
tuned gains on held-out patients (the population drawn with tune.holdout.seed):
each one's mean and CVaR loss there, with its terms.
"""

import argparse
import json
import time
from pathlib import Path

import docpage
import jax.numpy as jnp
import numpy as np

import absynth
from absynth import jaxenv
from absynth.study.commands import tune, tune_problem
from absynth.study.config import sweep_file

CONFIG = absynth.CHECKOUT / "sweeps" / "tune_population.toml"
INTRO = """\
`absynth tune sweeps/tune_population.toml` tunes k and eps for C = [0 1 0 3] over
a population of patients (CVaR of their losses, `tune.risk = "cvar"`); the same
file with its population replaced by the patient preset alone tunes them for the
nominal patient (the mean loss). Both are judged, with the start (k = eps = 0.2),
on {n} held-out patients drawn from the same population with another seed
(population seed {seed}): each subject's loss, their mean and their CVaR.
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="where the two tuning runs go (default: deleted)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    t_start = time.perf_counter()
    jaxenv.enable_compilation_cache()
    scratch = docpage.scratch()
    raw = sweep_file.apply_overrides(sweep_file.read_with_includes(CONFIG), args.set)
    population = sweep_file.resolve(raw)
    nominal_raw = json.loads(json.dumps(raw))
    pop = nominal_raw["subject"].pop("population")
    nominal_raw["subject"]["preset"] = pop.get("preset", "healthy")
    nominal_raw["tune"]["risk"] = "mean"
    nominal = sweep_file.resolve(nominal_raw)

    out = Path(args.out or scratch.name)
    thetas = {}
    for label, spec in (("nominal", nominal), ("population", population)):
        t0 = time.perf_counter()
        run_dir = tune.run(spec, out / label)
        tuned = sweep_file.read_with_includes(run_dir / "tuned.toml")["controller"]
        names = [k.split(".")[1] for k in spec.tune["free"]]
        thetas[label] = {n: np.asarray(tuned[n], float) for n in names}
        print(f"tuned for the {label}: {thetas[label]} ({time.perf_counter() - t0:.0f} s)")

    # Held-out patients: the population drawn with the holdout seed.
    held_raw = json.loads(json.dumps(raw))
    held_raw["subject"]["population"]["seed"] = raw["tune"]["holdout"]["seed"]
    held = sweep_file.resolve(held_raw)
    problem = tune_problem.Problem(held)
    sc, axes = problem.batch()
    refs = problem.references(sc, axes, problem.groups(problem.plan))
    alpha = held.tune["cvar_alpha"]
    rows = {"start": tune_problem.start_values(held)} | thetas
    n_held = problem.plan.shape[problem.plan.dims.index("subject")]
    body = [
        INTRO.format(n=n_held, seed=held_raw["subject"]["population"]["seed"]),
        f"| gains | k | eps | mean loss | CVaR {alpha:g} | "
        + " | ".join(tune_problem.TERMS)
        + " |",
        "| --- | ---: | ---: | ---: | ---: | "
        + " | ".join("---:" for _ in tune_problem.TERMS)
        + " |",
    ]
    for label, theta in rows.items():
        th = {n: jnp.asarray(v, jnp.float32) for n, v in theta.items()}
        _, terms = problem.evaluate(th, sc, axes, refs)
        per = np.asarray(terms["per_subject"], float)
        worst = np.sort(per)[::-1][: max(1, int(np.ceil(alpha * len(per))))].mean()
        body.append(
            f"| {label} | {float(theta['k']):.3f} | {float(theta['eps']):.3f} | "
            f"{per.mean():.4g} | {worst:.4g} | "
            + " | ".join(f"{float(terms[k]):.4g}" for k in tune_problem.TERMS)
            + " |"
        )
    scratch.cleanup()
    title = "Tuned for the nominal patient, or for a population of patients"
    docpage.write("robust_tuning.py", title, body, t_start)


if __name__ == "__main__":
    main()

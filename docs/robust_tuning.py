"""Tuned for the nominal patient, or for a population of patients: judged on held-out ones.

    python docs/robust_tuning.py [--out DIR] [--set KEY=VALUE ...]

Tunes k and eps of ``sweeps/tune_population.toml`` twice: once for its nominal
subject (the patient preset alone, the loss its mean), once for its population
(the config as it is: CVaR over 8 patients). Then evaluates the start and both
tuned gains on held-out patients (the population drawn with tune.holdout.seed)
and prints each one's mean and CVaR loss there, with its terms.
"""

import argparse
import json
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from absynth import jaxenv
from absynth.study.commands import tune, tune_problem
from absynth.study.config import sweep_file

CONFIG = Path(__file__).resolve().parents[1] / "sweeps" / "tune_population.toml"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=f"results/robust_tuning-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    jaxenv.enable_compilation_cache()
    raw = sweep_file.apply_overrides(sweep_file.read_with_includes(CONFIG), args.set)
    population = sweep_file.resolve(raw)
    nominal_raw = json.loads(json.dumps(raw))
    pop = nominal_raw["subject"].pop("population")
    nominal_raw["subject"]["preset"] = pop.get("preset", "healthy")
    nominal_raw["tune"]["risk"] = "mean"
    nominal = sweep_file.resolve(nominal_raw)

    out = Path(args.out)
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
    print(
        f"\nheld-out patients: {problem.plan.shape[problem.plan.dims.index('subject')]} "
        f"(population seed {held_raw['subject']['population']['seed']})\n"
    )
    print(
        f"| gains | k | eps | mean loss | CVaR {alpha:g} | " + " | ".join(tune_problem.TERMS) + " |"
    )
    print(
        "| --- | ---: | ---: | ---: | ---: | "
        + " | ".join("---:" for _ in tune_problem.TERMS)
        + " |"
    )
    for label, theta in rows.items():
        th = {n: jnp.asarray(v, jnp.float32) for n, v in theta.items()}
        _, terms = problem.evaluate(th, sc, axes, refs)
        per = np.asarray(terms["per_subject"], float)
        worst = np.sort(per)[::-1][: max(1, int(np.ceil(alpha * len(per))))].mean()
        print(
            f"| {label} | {float(theta['k']):.3f} | {float(theta['eps']):.3f} | "
            f"{per.mean():.4g} | {worst:.4g} | "
            + " | ".join(f"{float(terms[k]):.4g}" for k in tune_problem.TERMS)
            + " |"
        )


if __name__ == "__main__":
    main()

"""The constraint field's residual, power and step-to-step jitter at k = 1, 100, 300 and
1000 across control periods (one physics step each), for the healthy subject with and
without its noise, beside the gain the sampled-loop check accepts at each period.

    python benchmarks/field_stability.py 0.001 0.0005 0.00025 0.000125 0.00008 0.00004

Writes benchmarks/results/field_stability.json (NOTES.md, "The field's stability
bound"); each dt compiles one program (about 20 s on an H200, longer on a CPU).
"""

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim import metrics, rollout
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.types import SimConfig
from absynth.study.analysis import sampled_field

C = [[0.0, 1.0, 0.0, 3.0]]
GAINS = [1.0, 100.0, 300.0, 1000.0]
SUBJECTS = {
    "quiet": subj.healthy()._replace(noise_sd=0.0, noise_floor=0.0, duration_cv=0.0, aim_sd=0.0),
    "noisy": subj.healthy(),
}
NAMES = ("constraint_residual", "mean_power", "unstable", "field_jitter", "diverged")


def measure(dt: float, subject) -> dict:
    """Every gain at one control period, one compiled program."""
    plant = plant_lib.build_plant(dt=dt)
    cfg = SimConfig(duration=1.5)

    def one(k):
        sc = rollout.make_scenario(plant, k=k, C=C, subject=subject)
        m = metrics.outcome_metrics(rollout.rollout(plant, cfg, sc), cfg, dt)
        return [m[n] for n in NAMES]

    values = jax.jit(jax.vmap(one))(jnp.asarray(GAINS))
    out = {n: np.asarray(v).tolist() for n, v in zip(NAMES, values, strict=True)}
    bound = sampled_field.accepted_gains([(subject, plant_lib.default_params())], [C], dt)[0, 0]
    return out | {"k": GAINS, "bound": float(bound)}


def main(dts):
    out = {}
    for dt in dts:
        for name, subject in SUBJECTS.items():
            t = time.time()
            r = out[f"{dt}/{name}"] = measure(dt, subject)
            print(f"dt {dt * 1e3:.4g} ms {name} ({time.time() - t:.0f} s) bound {r['bound']:.0f}")
            for i, k in enumerate(GAINS):
                print(
                    f"  k {k:6g}: residual {r['constraint_residual'][i]:.4f} power "
                    f"{r['mean_power'][i]:+.4f} W jitter {r['field_jitter'][i]:.3f} "
                    f"unstable {bool(r['unstable'][i])} diverged {bool(r['diverged'][i])}",
                    flush=True,
                )
    dest = Path(__file__).parent / "results" / "field_stability.json"
    dest.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main([float(x) for x in sys.argv[1:]] or [0.001, 0.0005])

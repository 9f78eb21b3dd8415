"""Does every accepted gain converge in the physics step, at ABLE's fixed 1 kHz control?

For each coupling, the lightest and the heaviest subject of the ANSUR population
(and each start posture of the presets), gains from 0 up to the bound the gain check
accepts: residual and power at ``substeps`` physics steps per control period against
``4 * substeps``, the robot's 1 ms period fixed (the motor's and the muscles' torques
held between its updates).

    python benchmarks/physics_convergence.py 1 2 4
    python benchmarks/physics_convergence.py 1 --config sweeps/workspace_k_eps.toml

With ``--config`` the couplings are the sweep's (every C it runs) and the start postures
its subjects' (both ANSUR extremes at each). Writes
benchmarks/results/physics_convergence-<device>[-<config>].json and prints the table; a
row passes where both differ by at most 2 % (the residual, and the power where it is
over 1 mW). Each substep count compiles one program.
"""

import json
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
from absynth.study.config.population import ANSUR_II as ANSUR

TOLERANCE = 0.02  # the issue's: within 2 % of the run at a quarter of the step
POWER_FLOOR = 1e-3  # [W] below it a power is compared absolutely (k = 0 has none)
FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)  # of each lane's accepted bound
COUPLINGS = {
    "natural [0 .75 0 1]": [[0.0, 0.75, 0.0, 1.0]],
    "mode 3 [0 1 0 3]": [[0.0, 1.0, 0.0, 3.0]],
    "shoulder-elbow [1 0 0 -1]": [[1.0, 0.0, 0.0, -1.0]],
}
NAMES = ("constraint_residual", "mean_power", "field_jitter", "unstable", "diverged")


def _extreme(sex, sign):
    """A subject 1.645 SD from the ANSUR mean in stature and body mass (5th/95th pct)."""
    t = ANSUR[sex]
    mu, sd = t["height"]
    z = 1.645 * sign
    return {"height": mu + z * sd, "mass": t["mass"] * float(np.exp(z * t["ln_mass_sd"])),
            "female": float(sex == "female")}  # fmt: skip


def subjects(bases=None):
    """Both ANSUR extremes on each base subject (default: the presets)."""
    bases = bases or {name: subj.PRESETS[name]() for name in sorted(subj.PRESETS)}
    out = {}
    for body, (sex, sign) in {"lightest": ("female", -1), "heaviest": ("male", +1)}.items():
        for preset, base in bases.items():
            out[f"{body}/{preset}"] = base._replace(**_extreme(sex, sign))
    # one posture per distinct start posture of the presets
    seen, kept = set(), {}
    for name, s in out.items():
        key = (name.split("/")[0], tuple(np.round(np.asarray(s.start_posture, float), 6)))
        if key not in seen:
            seen.add(key)
            kept[name] = s
    return kept


def lanes(control_dt, couplings=None, bases=None):
    rows = []
    for sname, s in subjects(bases).items():
        for cname, C in (couplings or COUPLINGS).items():
            person = (s, plant_lib.default_params())
            bound = float(sampled_field.accepted_gains([person], [C], control_dt)[0, 0])
            for f in FRACTIONS:
                rows.append({"subject": sname, "coupling": cname, "C": C, "k": f * bound,
                             "fraction": f, "bound": bound, "params": s})  # fmt: skip
    return rows


def measure(plant, substeps, rows, duration):
    cfg = SimConfig(duration=duration, substeps=substeps)
    stack = lambda xs: jax.tree_util.tree_map(lambda *v: jnp.stack(v), *xs)  # noqa: E731
    scs = stack([
        rollout.make_scenario(plant, k=r["k"], C=r["C"], subject=r["params"]) for r in rows
    ])  # fmt: skip

    def one(sc):
        m = metrics.outcome_metrics(rollout.rollout(plant, cfg, sc), cfg, plant.dt)
        return [m[n] for n in NAMES]

    t = time.perf_counter()
    out = jax.block_until_ready(jax.jit(jax.vmap(one))(scs))
    return {n: np.asarray(v, float) for n, v in zip(NAMES, out, strict=True)}, (
        time.perf_counter() - t
    )


def _rel(a, b, floor=0.0):
    return abs(a - b) / max(abs(b), floor) if max(abs(b), floor) > 0 else abs(a - b)


def from_config(path):
    """``(couplings, base subjects, control period)`` of a sweep file: every C it runs and
    each distinct subject (its start posture, pointer, impedance) it simulates."""
    from absynth.study.config import grid, sweep_file

    spec = sweep_file.load(path)
    plan = grid.make_plan(spec, check=lambda s, t: [""] * len(t))
    _, Cs = grid.gains_and_couplings(spec)
    couplings = {f"C {np.round(np.asarray(C, float), 3).tolist()}": np.asarray(C, float).reshape(
        -1, 4).tolist() for C in Cs}  # fmt: skip
    bases = {f"subject {i}": s for i, s in enumerate(plan.subjects())}
    return couplings, bases, spec.sim["control_dt"]


def main(counts, duration=1.5, control_dt=plant_lib.DEFAULT_DT, config=None):
    couplings, bases = None, None
    if config:
        couplings, bases, control_dt = from_config(config)
    plant = plant_lib.build_plant(dt=control_dt)
    rows = lanes(control_dt, couplings, bases)
    device = jax.devices()[0].device_kind
    results, rates = {}, {}
    for s in sorted({c for n in counts for c in (n, 4 * n)}):
        results[s], rates[s] = measure(plant, s, rows, duration)
        print(f"substeps {s:3d} (physics {control_dt / s * 1e3:.4g} ms): {rates[s]:.1f} s "
              f"with compile, {len(rows)} lanes", flush=True)  # fmt: skip
    table = []
    for n in counts:
        a, b = results[n], results[4 * n]
        worst = 0.0
        for i, r in enumerate(rows):
            dr = _rel(a["constraint_residual"][i], b["constraint_residual"][i])
            dp = _rel(a["mean_power"][i], b["mean_power"][i], POWER_FLOOR)
            ok = dr <= TOLERANCE and dp <= TOLERANCE and not a["diverged"][i]
            worst = max(worst, dr, dp)
            table.append({"substeps": n, "reference_substeps": 4 * n,
                          **{k: r[k] for k in ("subject", "coupling", "fraction", "k", "bound")},
                          "residual": a["constraint_residual"][i],
                          "residual_reference": b["constraint_residual"][i],
                          "power": a["mean_power"][i], "power_reference": b["mean_power"][i],
                          "residual_change": dr, "power_change": dp,
                          "unstable": bool(a["unstable"][i]), "passes": bool(ok)})  # fmt: skip
        fails = [t for t in table if t["substeps"] == n and not t["passes"]]
        print(f"\nphysics step {control_dt / n * 1e3:.4g} ms against {control_dt / n / 4 * 1e3:.4g}"
              f" ms, control {control_dt * 1e3:g} ms: {len(rows) - len(fails)}/{len(rows)} within "
              f"{TOLERANCE:.0%} (worst change {worst:.1%})")  # fmt: skip
        print(f"  {'subject':20s} {'coupling':26s} {'k/bound':>7s} {'k':>7s} {'residual':>9s}"
              f" {'change':>7s} {'power W':>9s} {'change':>7s}")  # fmt: skip
        for t in table:
            if t["substeps"] != n:
                continue
            print(f"  {t['subject']:20s} {t['coupling']:26s} {t['fraction']:7.2f} {t['k']:7.1f} "
                  f"{t['residual']:9.4f} {t['residual_change']:7.1%} {t['power']:+9.4f} "
                  f"{t['power_change']:7.1%}{'' if t['passes'] else '  FAILS'}")  # fmt: skip
    stem = "-" + Path(config).stem if config else ""
    dest = Path(__file__).parent / "results" / (
        "physics_convergence-" + device.replace(" ", "_").lower() + stem + ".json"
    )
    summary = {"device": device, "control_dt": control_dt, "duration": duration,
               "tolerance": TOLERANCE, "seconds_with_compile": rates}  # fmt: skip
    dest.write_text(json.dumps(summary | {"rows": table}, indent=1))
    print(f"\nwrote {dest}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("substeps", nargs="*", type=int, default=[1, 2],
                    help="physics steps per control update to test, each against 4x")
    ap.add_argument("--config", help="take the couplings and subjects from this sweep file")
    a = ap.parse_args()
    main(a.substeps, config=a.config)

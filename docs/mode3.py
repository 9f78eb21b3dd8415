"""Mode 3, quantified: how much of k acts along the arm's redundant direction, and what
each gain costs the hand.

The seed's mode 3 imposes C = [0 1 0 3] at k = 1 N m s/rad and reports that the
coordination moved toward it. A constraint field ``-k P_C qdot`` acts on the
joint velocity's component along C's row space; the subject's task (the hand's
path) fixes every joint velocity but the speed ``s`` along the arm's null
direction ``n``, so only the part of the field along ``n`` can change the
coordination without the hand. At the start posture that part is
``k |C_hat . n|^2`` (C_hat the unit row): this page computes it for C = [0 1 0 3]
and a feasible neighbour [0 1 0 2], then runs a gain ladder (k = 0.5 ... 8) of each
on the healthy subject, 8 familiarised reaches per point against the same
subject's transparent reaches, and tabulates how far each moves the coordination
(``shift_toward_C``: 0 unchanged, 1 C obeyed), its residual, the dissipated
power and the hand-path cost.

    python docs/mode3.py            # writes docs/mode3.md (about 3 minutes on 2 cores)
"""

import time
from pathlib import Path

import docpage
import numpy as np
import xarray as xr

from absynth.sim import subject
from absynth.study.analysis import reachability

GAINS = [0.5, 1.0, 2.0, 4.0, 8.0]
COUPLINGS = {
    "[0 1 0 3] (the seed's)": [0.0, 1.0, 0.0, 3.0],
    "[0 1 0 2] (feasible)": [0.0, 1.0, 0.0, 2.0],
}
SWEEP = """
[run]
name = "mode3_ladder"
seed = 0
repetitions = 8

[sim]
duration = 2.0

[controller]
k = {gains}
eps = 0.0
C = {couplings}

[subject]
preset = "healthy"

[targets]
points = [[0.10, 0.30, -0.20]]
"""


def along_null(c):
    """|C_hat . n|^2 at the start posture: the share of k along the redundant direction."""
    s = subject.healthy()
    arm = reachability.ArmKinematics(s)
    _, J = arm.kinematics(np.asarray(s.start_posture, float))
    n = reachability.null_direction(J)
    c = np.asarray(c, float) / np.linalg.norm(c)
    return float((c @ n) ** 2)


def main():
    t0 = time.perf_counter()
    couplings = [[c] for c in COUPLINGS.values()]
    with docpage.scratch() as tmp:
        cfg = Path(tmp) / "ladder.toml"
        cfg.write_text(SWEEP.format(gains=GAINS, couplings=couplings))
        run = docpage.sweep(cfg, Path(tmp) / "run")
        with xr.open_dataset(run / "metrics.nc", engine="scipy") as ds:
            ds = ds.load()
    c_dim = next(d for d in ds.dims if d.startswith("C"))
    lines = [
        "The healthy subject, the seed's target, 8 familiarised reaches per point against "
        "the same subject's transparent reaches; means over the reaches.",
        "",
        "At the start posture only a share |C_hat . n|^2 of the field's gain acts along "
        "the arm's redundant direction n, the one direction the field can move without "
        "moving the hand:",
        "",
        "| C | feasible at the seed's target | abs(C_hat . n)^2 |",
        "| --- | --- | ---: |",
    ]
    s = subject.healthy()
    for name, c in COUPLINGS.items():
        reason = reachability.check_targets(
            s._replace(synergy=np.asarray(c)), [subject.PAPER_TARGET]
        )[0]
        lines.append(
            f"| {name} | {'yes' if not reason else 'no: ' + reason} | {along_null(c):.3f} |"
        )
    lines += [
        "",
        "The gain ladder:",
        "",
        "| C | k [N m s/rad] | shift toward C | residual of C | mean power [W] | "
        "hand path dev RMS [mm] | movement time [s] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for i, name in enumerate(COUPLINGS):
        for k in GAINS:
            p = ds.isel({c_dim: i}).sel(k=k)

            def m(v, p=p):
                return float(p[v].mean())

            lines.append(
                f"| {name} | {k:g} | {m('shift_toward_C'):.3f} | {m('constraint_residual'):.3f} | "
                f"{m('mean_power'):.3f} | {m('hand_path_dev_rms') * 1e3:.1f} | "
                f"{m('movement_time'):.3f} |"
            )
    for i, name in enumerate(COUPLINGS):
        shift = ds["shift_toward_C"].isel({c_dim: i})
        shift = shift.mean([d for d in shift.dims if d != "k"])
        half = [k for k in GAINS if float(shift.sel(k=k)) >= 0.5]
        dev = (
            float(ds["hand_path_dev_rms"].isel({c_dim: i}).sel(k=half[0]).mean()) if half else None
        )
        lines += [
            "",
            f"{name}: the coordination moves half of the way from k = {half[0]:g} on, at "
            f"{dev * 1e3:.1f} mm of hand-path deviation"
            if half
            else f"{name}: no gain of the ladder moves the coordination half of the way",
        ]
    lines += [
        "",
        "Reading it: the seed's k = 1 is a weak field along n for either C, so mode 3 moves "
        "the coordination only part of the way whatever C's feasibility; the shift grows "
        "with k, and so do the dissipated power and the hand-path cost. The 50 % bar of "
        "`experiments/crocher_seed.toml`'s mode-3 claim is an assumption (the seed gives no "
        "size); this table says which gain would meet it and at what cost to the hand.",
        "",
    ]
    docpage.write("mode3.py", "Mode 3, quantified", lines, t0)


if __name__ == "__main__":
    main()

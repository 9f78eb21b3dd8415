"""Which two-joint synergies the simulated person shows, across the whole family.

For every joint pair (i, j) and slope s of ``qdot_j = s qdot_i`` on a grid, the
healthy subject is given the synergy ``c = e_j - s e_i`` and runs the seed's
mode 1 (k = 0, 8 pointings, 2 s, the seed's target, the default exo), as
``docs/subject_ablation.py`` does. Each synergy gets:

* its feasibility and identifiability at the target, host-side in MuJoCo C
  (``reachability.identifiability``): whether a reach that holds it exactly
  exists there, and if so the margin ``1 - r2`` of the runner-up pair on that
  ideal reach, the most r2 the built-in pair may lose and still be ranked first;
* the simulated identification: the most linear pair, the built-in pair's r2
  and slope; recovered when the built-in pair is the most linear and its slope
  is within 10 % (the subject issue's bar, ``SLOPE_TOLERANCE``). It reads the
  exo's joint velocities, as the seed's encoders did;
* the same identification on the person's own joint velocities (the arm's, at
  100 Hz over the same reaching phase), which no encoder sees: where the two
  differ, the exo follows the arm through its compliant cuffs, not the subject
  its synergy;
* the hold sway: the largest, over the pointings, RMS joint speed of the arm
  in the hold after the reach.

Writes the page and its figure (practised and complete, both):

    python docs/synergy_map.py           # docs/synergy_map.md, docs/synergy_map.png
    python docs/synergy_map.py --quiet   # noise, variability off: tables to stdout
"""

import argparse
import io
import sys
import time
from collections import Counter

import matplotlib

matplotlib.use("Agg")
import docpage  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from subject_ablation import (  # noqa: E402
    COMPLETE,
    POINTINGS,
    PRACTISED,
    QUIET,
    SLOPE_TOLERANCE,
    arm_identification,
    identify_row,
    mode_1,
)

from absynth import jaxenv  # noqa: E402
from absynth.sim import batch, metrics, subject  # noqa: E402
from absynth.sim import plant as plant_lib  # noqa: E402
from absynth.sim.types import SimConfig
from absynth.study.analysis import (
    identify,  # noqa: E402
    reachability,
)

HOLD_AFTER = 0.2  # the hold starts this long after the reaching phase ends [s]
SLOPES = (-3, -2, -1.5, -1.25, -1, -0.75, -0.5, -0.25, 0.25, 0.5, 0.75, 1, 1.25, 1.5, 2, 3)
MARGIN_BINS = (0.0, 0.05, 0.10, 0.15, 0.20, 1.0)


def synergy(i, j, s):
    """The unit-free row ``c`` with ``c . qdot = 0`` iff ``qdot_j = s qdot_i`` (0-based)."""
    c = np.zeros(4)
    c[i], c[j] = -s, 1.0
    return c


def evaluate(engine, plant, i, j, s, overrides, device=PRACTISED):
    subj = subject.healthy()._replace(synergy=synergy(i, j, s), **overrides)
    ident = reachability.identifiability(subj, subject.PAPER_TARGET)
    row = {
        "ij": (i, j),
        "pair": f"q{i + 1}-q{j + 1}",
        "s": s,
        "margin": ident["margin"],
        "exposure": reachability.synergy_posedness(subj),
    }
    if ident["reason"]:
        return row | {"feasible": False, "reason": ident["reason"]}
    out = mode_1(engine, plant, subj, plant.defaults, device=device)
    r = identify_row(out, subj.synergy)
    others = [
        p["r2"] for p in identify.pairwise(metrics_cov(out)) if tuple(p["pair"]) != (i + 1, j + 1)
    ]
    lead = r["r2"] - max(others)
    arm = arm_identification(out, subj.synergy, engine.cfg.decimation * plant.dt)
    return (
        row
        | arm
        | tightest_joint(reachability.aim_spread(subj, subject.PAPER_TARGET))
        | {
            "in_stop": in_ables_stop(out, plant),
            "hold_sway": hold_sway(out, engine.cfg.decimation * plant.dt),
            "feasible": True,
            "best": r["best"],
            "best_r2": r["best_r2"],
            "r2": r["r2"],
            "slope": r["slope"],
            "slope_err": r["slope_err"],
            "lead": lead,
            "diverged": r["diverged"],
            "recovered": r["recovered"],
        }
    )


def hold_sway(out, sample_dt):
    """The largest, over the pointings, RMS joint speed of the arm in the hold: from
    ``HOLD_AFTER`` past the reaching phase to the trial's end [rad/s]. A person on
    the target sways, but does not swing about its redundant direction."""
    qdot = np.asarray(out.trace.arm_qdot)
    t = np.arange(qdot.shape[1]) * sample_dt
    hold = t[None, :] > np.asarray(out.reach_window)[:, None] + HOLD_AFTER
    speed2 = np.sum(qdot**2, axis=2)
    return float(np.sqrt(np.max(np.sum(speed2 * hold, 1) / np.maximum(np.sum(hold, 1), 1))))


def tightest_joint(spread):
    """The joint whose end posture the subject's aim scatter brings nearest a stop, in
    units of that scatter: ``room / sd`` at the end of the exactly held reach."""
    z = spread["room"] / np.maximum(spread["sd"], 1e-12)
    k = int(np.argmin(z))
    return {"tight": f"q{k + 1}", "room": spread["room"][k], "aim_sd": spread["sd"][k], "z": z[k]}


def in_ables_stop(out, plant):
    """How many pointings take an exo joint past one of ABLE's stops (100 Hz traces)."""
    q = np.asarray(out.trace.q)
    past = (q < plant.exo_range[:, 0]) | (q > plant.exo_range[:, 1])
    return int(np.sum(np.any(past, axis=(1, 2))))


def null_dispersed(subj, variance):
    """Pairwise regressions of the exactly held reach plus dispersion along its null space.

    The one-parameter picture of the simulated subject: its joint velocity is the
    held reach's plus ``xi n``, motion along the arm's redundant direction ``n``
    (which the hand task does not see), uncorrelated with the reach and scaled
    with the joint speed, ``variance`` its share of the mean squared joint speed.
    """
    qdot, null, _ = reachability.held_reach(subj, subject.PAPER_TARGET)
    speed2 = np.sum(qdot**2, axis=1)
    cov = np.cov(qdot.T, bias=True) + variance * np.einsum("t,ti,tj->ij", speed2, null, null) / len(
        qdot
    )
    return identify.pairwise(cov)


def calibrate(variance_of_r2, target_r2):
    """The null-space variance at which the default subject's pair has the simulated r2."""
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if variance_of_r2(mid) > target_r2 else (lo, mid)
    return 0.5 * (lo + hi)


def predict(rows, overrides):
    """Each feasible row's most linear pair as ``null_dispersed`` predicts it, with the
    null-space variance calibrated on the seed's synergy (q2-q4, -0.75)."""
    seed = next(r for r in rows if r["pair"] == "q2-q4" and r["s"] == -0.75)
    healthy = subject.healthy()._replace(**overrides)

    def r2_of_seed_pair(variance):
        return next(p["r2"] for p in null_dispersed(healthy, variance) if p["pair"] == (2, 4))

    variance = calibrate(r2_of_seed_pair, seed["r2"])
    for r in rows:
        if r["feasible"]:
            subj = healthy._replace(synergy=synergy(*r["ij"], r["s"]))
            best = max(null_dispersed(subj, variance), key=lambda p: p["r2"])
            r["predicted"] = "q{}-q{}".format(*best["pair"])
            r["variance"] = variance


def metrics_cov(out):
    return metrics.velocity_covariance(metrics.pooled(out.sums))


def diverged(r):
    return f" ({r['diverged']}/{POINTINGS} diverged)" if r["diverged"] else ""


def report(rows, w):
    feasible = [r for r in rows if r["feasible"]]
    recovered = [r for r in feasible if r["recovered"]]
    w("| pair | slope s | c . n at the start | held exactly: margin | most linear pair (r2) | ")
    w("predicted most linear | built pair r2 | lead over the next pair | slope (error) | ")
    w("recovered | the arm's own: most linear pair, slope (error) | hold sway [rad/s] | ")
    w("aim scatter at the end: tightest joint, room / SD [rad] | pointings in ABLE's stops |\n")
    w("| --- | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | --- | --- | ---: | --- ")
    w("| ---: |\n")
    for r in rows:
        head = f"| {r['pair']} | {r['s']:+g} | {r['exposure']:.2f} |"
        if not r["feasible"]:
            w(f"{head} - | {r['reason']} | | | | | - | | | | |\n")
            continue
        w(
            f"{head} {r['margin']:.3f} | {r['best']} ({r['best_r2']:.3f}) | {r['predicted']} | "
            f"{r['r2']:.3f} | {r['lead']:+.3f} | {r['slope']:+.3f} ({r['slope_err']:.1%}) | "
            f"{'yes' if r['recovered'] else 'no'}{diverged(r)} | {r['arm_best']}, "
            f"{r['arm_slope']:+.3f} ({r['arm_slope_err']:.1%}) | {r['hold_sway']:.2f} | "
            f"{r['tight']}, {r['room']:.3f} / {r['aim_sd']:.3f} | {r['in_stop']} |\n"
        )
    ranked_first = [r for r in feasible if r["best"] == r["pair"]]
    slope_ok = [r for r in feasible if r["slope_err"] <= SLOPE_TOLERANCE]
    w(f"\n{len(rows)} synergies: {len(feasible)} can be held along the reach to the seed's ")
    w(f"target. Of these, {len(ranked_first)} have the built-in pair ranked most linear, ")
    w(f"{len(slope_ok)} the built-in pair's slope within 10 %, and {len(recovered)} both ")
    w("(recovered, no pointing diverged).\n\n")
    sway = sorted(feasible, key=lambda r: -r["hold_sway"])
    w(f"Hold sway (the largest RMS joint speed of a pointing's hold, from {HOLD_AFTER:g} s ")
    w(f"after its reach): median {np.median([r['hold_sway'] for r in feasible]):.2f} rad/s; ")
    w("largest " + ", ".join(f"{r['pair']} {r['s']:+g} {r['hold_sway']:.2f}" for r in sway[:3]))
    w(".\n\n")
    stopped = [r for r in feasible if r["in_stop"]]
    w(f"{len(stopped)} synerg{'y has' if len(stopped) == 1 else 'ies have'} a pointing ")
    w("in one of ABLE's stops")
    w(
        "".join(
            f"; {r['pair']} {r['s']:+g} {r['in_stop']}/{POINTINGS}, {r['tight']} room "
            + f"{r['room']:.3f} rad against an aim-scatter SD of {r['aim_sd']:.3f}"
            for r in stopped
        )
    )
    tight = [r for r in feasible if r["z"] < 2]
    w(f". {len(tight)} end{'s' if len(tight) == 1 else ''} within 2 SD of the aim ")
    w("scatter from a stop: ")
    w(", ".join(f"{r['pair']} {r['s']:+g} ({r['z']:.2f} SD)" for r in tight) or "none")
    w(".\n\n")
    arm = [r for r in feasible if r["arm_recovered"]]
    w(f"On the arm's own joint velocities, {len(arm)} of {len(feasible)} are recovered ")
    w(f"({sum(r['arm_best'] == r['pair'] for r in feasible)} pair first, ")
    w(f"{sum(r['arm_slope_err'] <= SLOPE_TOLERANCE for r in feasible)} slope within 10 %); ")
    only_arm = [r for r in arm if not r["recovered"]]
    w("recovered there and not through the exo: ")
    w(", ".join(f"{r['pair']} {r['s']:+g}" for r in only_arm) or "none")
    w(".\n\n")
    agree = sum(r["predicted"] == r["best"] for r in feasible)
    held = sum(r["best"] == r["pair"] for r in feasible)
    always = sum(r["best"] == "q3-q4" for r in feasible)
    w("The held reach plus motion along the arm's null direction (its variance ")
    w(f"{feasible[0]['variance']:.3f} of the mean squared joint speed, set so that the seed's ")
    w(f"q2-q4 synergy has its simulated r2) predicts the most linear pair of {agree} of ")
    w(f"{len(feasible)}; the held reach alone (its own pair, always) {held}, and ")
    w(f'"always q3-q4" {always}. It misses: ')
    misses = [r for r in feasible if r["predicted"] != r["best"]]
    w(
        "; ".join(
            f"{r['pair']} {r['s']:+g} (simulated {r['best']}, predicted {r['predicted']})"
            for r in misses
        )
        + ".\n\n"
    )
    winners = Counter(r["best"] for r in feasible if r["best"] != r["pair"])
    w("Where another pair is ranked most linear, it is: ")
    w(", ".join(f"{p} ({n})" for p, n in winners.most_common()) + ".\n\n")
    w("| margin of the exactly held reach | feasible synergies | recovered |\n")
    w("| --- | ---: | ---: |\n")
    for lo, hi in zip(MARGIN_BINS[:-1], MARGIN_BINS[1:], strict=True):
        inside = [r for r in feasible if lo <= r["margin"] < hi]
        got = sum(r["recovered"] for r in inside)
        w(f"| {lo:.2f}-{hi:.2f} | {len(inside)} | {got} |\n")
    by_pair = {}
    for r in feasible:
        by_pair.setdefault(r["pair"], [0, 0])
        by_pair[r["pair"]][0] += 1
        by_pair[r["pair"]][1] += r["recovered"]
    w("\n| pair | feasible synergies | recovered |\n| --- | ---: | ---: |\n")
    for pair, (n, got) in sorted(by_pair.items()):
        w(f"| {pair} | {n} | {got} |\n")


def figure(rows, path):
    """Lead of the built-in pair against the ideal reach's margin: one colour per pair,
    filled where the synergy is recovered."""
    feasible = [r for r in rows if r["feasible"]]
    fig, ax = plt.subplots(figsize=(6.6, 4.4), layout="constrained")
    for k, (i, j) in enumerate(identify.PAIRS):
        pair = f"q{i + 1}-q{j + 1}"
        pts = [r for r in feasible if r["pair"] == pair]
        colour = f"C{k}"
        ax.scatter(
            [r["margin"] for r in pts],
            [r["lead"] for r in pts],
            s=26,
            edgecolors=colour,
            facecolors=[colour if r["recovered"] else "none" for r in pts],
            label=pair,
        )
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("margin of the reach that holds the synergy exactly (1 - runner-up r$^2$)")
    ax.set_ylabel("simulated: built-in pair r$^2$ - best other pair's")
    ax.set_title("Two-joint synergies at the seed's target (mode 1; filled: recovered)")
    legend = ax.legend(frameon=False, title="built-in pair", fontsize=8)
    for handle in legend.legend_handles:
        handle.set_facecolor("none")
    fig.savefig(path, dpi=110)


INTRO = """\
`docs/subject_ablation.md` tests a handful of built-in synergies; this page
tests the whole family, and how the answer depends on how much of the exo the
subject's learnt device model holds.

**What is run.** For each of the six joint pairs (i, j) and sixteen slopes s of
`qdot_j = s qdot_i` (+-0.25 to +-3), the healthy subject gets the synergy
`c = e_j - s e_i` and runs the seed's mode 1: k = 0, 8 pointings to the seed's
target, 2 s, default exo (dry friction, compensation errors, motor noise on).
The identification is `absynth paper`'s. A synergy is **recovered** when its
pair is the most linear and its slope is within 10 %. Twice: by a *practised*
subject (10 trials of the two-rate learner's closed form, a single reach's
default), and with a *complete* device model (the model check:
`Engine.complete_device_model`). **Feasible** means a minimum-jerk reach that
holds the synergy exactly exists at the target (`reachability.held_reach`,
MuJoCo C), 0.02 rad inside the arm's and ABLE's ranges, with `|c . n| >= 0.05`
along it. The column "the arm's own" identifies from the person's own joint
velocities (the arm's 100 Hz traces), which no encoder sees.

![the built-in pair's lead over the next pair against the held reach's margin](synergy_map.png)
"""


def run(engine, plant, overrides, device):
    rows = []
    for i, j in identify.PAIRS:
        for s in SLOPES:
            rows.append(evaluate(engine, plant, i, j, s, overrides, device))
            print(f"{rows[-1]['pair']} {s:+g} done", file=sys.stderr, flush=True)
    predict(rows, overrides)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="motor noise and trial-to-trial variability off (the mechanism check): "
        "its tables to stdout, the page left as it is",
    )
    args = parser.parse_args()
    t0 = time.perf_counter()
    jaxenv.enable_compilation_cache()
    plant = plant_lib.build_plant()
    engine = batch.Engine(plant, SimConfig(duration=2.0), log=None)
    if args.quiet:
        report(run(engine, plant, QUIET, PRACTISED), sys.stdout.write)
        return
    page = io.StringIO()
    for title, device in (
        ("Practised (10 trials)", PRACTISED),
        ("A complete device model", COMPLETE),
    ):
        rows = run(engine, plant, {}, device)
        if device == PRACTISED:
            figure(rows, docpage.DOCS / "synergy_map.png")
        page.write(f"\n## {title}\n\n")
        report(rows, page.write)
    title = "Which two-joint synergies does the simulated person show?"
    docpage.write("synergy_map.py", title, [INTRO, page.getvalue()], t0)


if __name__ == "__main__":
    main()

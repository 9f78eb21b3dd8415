"""Would more targets let the seed's pair ranking recover every synergy?

At the seed's one target, 11 of the 38 feasible two-joint synergies and the
patient preset cannot be told from q3-q4 by the pair ranking
(``docs/synergy_map.md``): a straight reach moves every joint with nearly the same
profile. This runs the same identification on 8 pointings spread over 8 targets,
one pointing each (pointing p to ``TARGETS[p]``), the corners of a cube of
+-``HALF_SIDE`` around the seed's target (Proietti et al. 2017 pointed to 8
targets with a 4-DOF exoskeleton). A
synergy counts when a reach that holds it exactly is feasible at all 8
(``reachability.identifiability`` over the 8). Everything else is ``docs/synergy_map.py``'s:
mode 1 (k = 0), the default exo, noise and variability on, the same 8 noise
seeds; recovered when the built-in pair is the most linear of the pooled
covariance and its slope is within 10 %.

    python docs/multi_target.py                    # writes docs/multi_target.md: +-5, +-3 cm
    python docs/multi_target.py --half-side 0.04   # one cube, its table to stdout
"""

import argparse
import io
import itertools
import sys
import time

import docpage
import numpy as np
from subject_ablation import identify_row, mode_1
from synergy_map import SLOPES, in_ables_stop, synergy, tightest_joint

from absynth import jaxenv
from absynth.sim import batch, subject
from absynth.sim import plant as plant_lib
from absynth.sim.types import SimConfig
from absynth.study.analysis import identify, reachability

HALF_SIDE = 0.05  # m: fixed before the first run (docs/multi_target.md)
CORNERS = np.array(list(itertools.product((-1, 1), repeat=3)))
TARGETS = subject.PAPER_TARGET + HALF_SIDE * CORNERS


def evaluate(engine, plant, name, subj, one, targets):
    """One synergy over ``targets``; ``one`` its ``identifiability`` at the seed's target."""
    row = {"name": name}
    pooled = reachability.identifiability(subj, targets)
    if pooled["reason"]:
        return row | {"counts": False, "reason": pooled["reason"]}
    out = mode_1(engine, plant, subj, plant.defaults, targets)
    r = identify_row(out, np.asarray(subj.synergy, float))
    tight = [tightest_joint(reachability.aim_spread(subj, t)) for t in targets]
    worst = int(np.argmin([t["z"] for t in tight]))
    return row | {
        "counts": True,
        "margin_one": one["margin"],
        "margin": pooled["margin"],
        "best": f"{r['best']} ({r['best_r2']:.3f})",
        "r2": r["r2"],
        "slope": f"{r['slope']:+.3f} ({r['slope_err']:.1%})",
        "diverged": r["diverged"],
        "diverged_at": np.flatnonzero(np.asarray(out.sums.diverged)).tolist(),
        "tight": f"{tight[worst]['tight']} at target {worst}, {tight[worst]['z']:.1f} SD",
        "in_stop": in_ables_stop(out, plant),
        "recovered": r["recovered"],
    }


HALF_SIDES = (HALF_SIDE, 0.03)  # the page's two cubes [m]
INTRO = """\
At the seed's one target, some of the feasible two-joint synergies and the
patient preset cannot be told from q3-q4 by the pair ranking
(`docs/synergy_map.md`): a straight reach moves every joint with nearly the same
profile. This runs the same identification on 8 pointings spread over 8 targets,
one pointing each, the corners of a cube around the seed's target (Proietti et
al. 2017 pointed to 8 targets with a 4-DOF exoskeleton). A synergy counts when a
reach that holds it exactly is feasible at all 8 (`reachability.identifiability`
over the 8). Everything else is `docs/synergy_map.py`'s: mode 1 (k = 0), the
default exo, noise and variability on, the subject practised 10 trials, the same
8 noise seeds; recovered when the built-in pair is the most linear of the pooled
covariance and its slope is within 10 %.
"""


def table(engine, plant, targets, w):
    """The identification at the 8 ``targets`` of the patient and every synergy of the
    family feasible at the seed's target, as a Markdown table and its counts."""
    rows = []
    cases = [("patient", subject.patient())] + [
        (f"q{i + 1}-q{j + 1} {s:+g}", subject.healthy()._replace(synergy=synergy(i, j, s)))
        for i, j in identify.PAIRS
        for s in SLOPES
    ]
    for name, subj in cases:
        one = reachability.identifiability(subj, subject.PAPER_TARGET)
        if one["reason"] and name != "patient":  # the family's feasible synergies only
            continue
        rows.append(evaluate(engine, plant, name, subj, one, targets))
        print(f"{name} done", file=sys.stderr, flush=True)
    w("| synergy | held exactly: margin, seed's target | pooled over the 8 | ")
    w("most linear pair (r2) | built pair r2 | slope (error) | recovered | ")
    w("aim scatter: tightest joint, room in SD | pointings in ABLE's stops |\n")
    w("| --- | ---: | ---: | --- | ---: | ---: | --- | --- | ---: |\n")
    for r in rows:
        if not r["counts"]:
            w(f"| {r['name']} | | | {r['reason']} at one of the 8 | | | - | | |\n")
            continue
        bad = f" (target {r['diverged_at']} diverged)" if r["diverged"] else ""
        w(
            f"| {r['name']} | {r['margin_one']:.3f} | {r['margin']:.3f} | {r['best']} | "
            f"{r['r2']:.3f} | {r['slope']} | {'yes' if r['recovered'] else 'no'}{bad} | "
            f"{r['tight']} | {r['in_stop']} |\n"
        )
    family = [r for r in rows if r["name"] != "patient"]
    counted = [r for r in family if r["counts"]]
    w(f"\n{len(family)} synergies feasible at the seed's target; {len(counted)} at all 8 ")
    w(f"targets, of which {sum(r['recovered'] for r in counted)} recovered. ")
    w(f"Diverged pointings: {sum(r.get('diverged', 0) for r in rows)}.\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--half-side", type=float, default=None, help="one cube's half-side [m], to stdout"
    )
    half = parser.parse_args().half_side
    t0 = time.perf_counter()
    jaxenv.enable_compilation_cache()
    plant = plant_lib.build_plant()
    engine = batch.Engine(plant, SimConfig(duration=2.0), log=None)
    if half is not None:
        table(engine, plant, subject.PAPER_TARGET + half * CORNERS, sys.stdout.write)
        return
    page = io.StringIO()
    for half in HALF_SIDES:
        page.write(f"\n## The corners of a cube of +-{half * 100:g} cm\n\n")
        table(engine, plant, subject.PAPER_TARGET + half * CORNERS, page.write)
    title = "Eight targets instead of one: what the pair ranking then recovers"
    docpage.write("multi_target.py", title, [INTRO, page.getvalue()], t0)


if __name__ == "__main__":
    main()

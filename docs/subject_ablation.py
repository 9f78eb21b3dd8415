"""Which exo and subject effects bend the simulated person's coordination in transparent mode.

Runs the seed's mode 1 (k = 0, 8 pointings, 2 s, the seed's target) with one
effect switched off at a time and identifies the coupling as ``absynth paper``
does (pairwise regressions of the pooled joint velocities, the most linear pair
kept); then the same for other built-in two-joint synergies. The subject has
practised in the exo as a single reach's subject has (``run.familiarisation``:
10 trials in the learner's closed form) unless a row says otherwise: naive, or
with a complete model of the device (``Engine.complete_device_model``). Writes
the page:

    python docs/subject_ablation.py     # writes docs/subject_ablation.md
"""

import io
import time

import docpage
import numpy as np

from absynth import jaxenv
from absynth.sim import batch, dynamics, metrics, rollout, subject, trees
from absynth.sim import plant as plant_lib
from absynth.sim.types import SimConfig
from absynth.study.analysis import identify, reachability

POINTINGS = 8
SLOPE_TOLERANCE = 0.10  # the subject issue's bar: the slope within 10 % of the built-in ratio
ZERO4 = np.zeros(4)
QUIET = {"noise_sd": 0.0, "noise_floor": 0.0, "duration_cv": 0.0, "aim_sd": 0.0}
EXO_OFF = {
    "dry_friction": ZERO4,
    "exo_damping": ZERO4,
    "gravity_id_error": 0.0,
    "friction_id_error": 0.0,
}
# Cuffs ten times the old default's stiffness (2 kN/m), with 60 N s/m of damping.
STIFF_CUFFS = {"cuff_stiffness": 2e4, "cuff_damping": 60.0}
# How much of the exo the subject's device model holds: practised (10 trials of the
# two-rate learner's closed form, a single reach's default), naive, longer practice,
# or complete (a model check).
PRACTISED, NAIVE, COMPLETE = 10, 0, "complete"
ABLATIONS = [
    ("default (practised, 10 trials)", {}, {}, PRACTISED),
    ("naive to the exo", {}, {}, NAIVE),
    ("practised 100 trials", {}, {}, 100),
    ("a complete device model", {}, {}, COMPLETE),
    ("no dry friction", {}, {"dry_friction": ZERO4}, PRACTISED),
    ("no compensation errors", {}, {"gravity_id_error": 0.0, "friction_id_error": 0.0}, PRACTISED),
    ("no motor noise", {"noise_sd": 0.0, "noise_floor": 0.0}, {}, PRACTISED),
    ("no trial-to-trial variability", {"duration_cv": 0.0, "aim_sd": 0.0}, {}, PRACTISED),
    ("no passive joint viscosity of the arm", {"joint_damping": 0.0}, {}, PRACTISED),
    ("no feedback delay (reflexes act at once)", {"feedback_delay": 0.0}, {}, PRACTISED),
    ("no synergy reflex", {"synergy_stiffness": 0.0, "synergy_damping": 0.0}, {}, PRACTISED),
    ("no exo friction, damping or errors", {}, EXO_OFF, PRACTISED),
    ("all of the above off", QUIET, EXO_OFF, PRACTISED),
    ("all off, a complete device model", QUIET, EXO_OFF, COMPLETE),
    ("all off, complete, cuffs 20 kN/m", QUIET, EXO_OFF | STIFF_CUFFS, COMPLETE),
]
SYNERGIES = [
    [0, 0.75, 0, 1],
    [0, 0.5, 0, 1],
    [0, 1.2, 0, 1],
    [1, 0, 0, -0.8],
    [1, 0, 0, 0.5],
    [0, 1, -1, 0],
    [1, 0, -0.5, 0],
    [0, 0, 1, -0.6],
    [1, -1, 0, 0],
]


def mode_1(engine, plant, subj, plant_params, targets=None, device=PRACTISED):
    """Mode 1's outcome: the docs' 8 noise seeds, all to the seed's target, or pointing p
    to ``targets[p]``, by a subject whose device model is ``device``: the number of
    practice trials it has had (the learner's closed form; 0 naive) or ``COMPLETE``."""
    sc = rollout.make_scenario(plant, subject=subj, plant_params=plant_params)
    sc = sc._replace(seed=np.arange(POINTINGS, dtype=np.uint32) * 7919 + 1)
    axes = trees.in_axes(sc, ("seed",))
    if targets is not None:
        sc, axes = sc._replace(target=np.asarray(targets, sc.target.dtype)), axes._replace(target=0)
    sc, axes = trees.naive_learnt(sc, axes)  # one compiled program for every device model
    if device == COMPLETE:
        sc, axes = engine.complete_device_model("outcome", sc, axes)
    elif device:
        sc, axes = engine.familiarise("outcome", sc, axes, trials=device)
    return engine.run("outcome", sc, axes)


def judge(cov, c):
    """The seed's identification from one joint-velocity covariance, against a built-in
    two-joint synergy row c: ``(best, built, (i, j), slope, slope_err)``, the most
    linear pair's regression, the built-in pair's, that pair (0-based), its built-in
    slope and the regression's relative slope error."""
    i, j = (int(k) for k in np.flatnonzero(c))
    built = next(p for p in identify.pairwise(cov) if tuple(p["pair"]) == (i + 1, j + 1))
    slope = -c[i] / c[j]
    err = abs(built["slope"] - slope) / abs(slope)
    return identify.most_linear_pair(cov), built, (i, j), slope, err


def identify_row(out, c):
    """The identification of mode 1 against a built-in two-joint synergy row c."""
    best, built, (i, j), slope, err = judge(
        metrics.velocity_covariance(metrics.pooled(out.sums)), c
    )
    per = metrics.velocity_covariance(out.sums)
    return {
        "built": f"q{i + 1}-q{j + 1}",
        "built_slope": slope,
        "best": "q{}-q{}".format(*best["pair"]),
        "best_r2": best["r2"],
        "r2": built["r2"],
        "r2_per": float(np.mean(per[:, i, j] ** 2 / (per[:, i, i] * per[:, j, j]))),
        "slope": built["slope"],
        "slope_err": err,
        "residual": float(np.mean(metrics.constraint_residual_of(np.asarray(c)[None], out.sums))),
        "cuff_force": float(np.mean((out.sums.cuff_upper + out.sums.cuff_wrist) / out.sums.steps)),
        # the device model's error: RMS of felt - expected cuff torque over the reach [N m]
        "device_error": float(np.mean(np.sqrt(out.sums.device_error_sq / (out.sums.steps * 1e-3)))),
        "diverged": int(np.sum(out.sums.diverged)),
        # the subject issue's bar, no pointing diverged
        "recovered": best["pair"] == built["pair"]
        and err <= SLOPE_TOLERANCE
        and not np.any(out.sums.diverged),
    }


def arm_identification(out, c, sample_dt):
    """The seed's identification (``judge``) on the arm's own joint velocities, which no
    encoder sees: the 100 Hz traces inside each pointing's reaching phase, pooled (as
    ``metrics.pooled`` pools the exo's 1 kHz sums), against the synergy row c."""
    t = np.arange(out.trace.arm_qdot.shape[1]) * sample_dt
    inside = t[None, :] < np.asarray(out.reach_window)[:, None]
    qdot = np.asarray(out.trace.arm_qdot)[inside & ~np.asarray(out.sums.diverged)[:, None]]
    best, built, _, _, err = judge(np.cov(qdot.T, bias=True), c)
    return {
        "arm_best": "q{}-q{}".format(*best["pair"]),
        "arm_slope": built["slope"],
        "arm_slope_err": err,
        "arm_recovered": best["pair"] == built["pair"] and err <= SLOPE_TOLERANCE,
    }


INTRO = """\
The test of the subject model (DESIGN section 5): in transparent mode (k = 0),
with the default exo (dry friction, compensation errors, noise all on), the
seed's identification (pairwise regressions of the pooled joint velocities of
8 pointings, the most linear pair kept) should recover the built-in coupling:
that pair first, its slope within 10 %. This subject has no oracle of the exo:
what it expects of the device is a model it learnt (`absynth/sim/learning.py`),
on its plan, never the exo's state of the moment. So how well it shows its
synergy depends on how much of the exo its model holds.

8 pointings, noise seeds 1, 7920, ...; 2 s reaches at 1 kHz; the seed's target;
float32. The subject is "practised" (10 trials of the two-rate learner's closed
form, a single reach's default: `run.familiarisation`) unless a row says
otherwise; "complete" is a model check, a device model refitted on the
subject's own reach until it holds all the exo's interaction the features can
represent (`Engine.complete_device_model`); "device model error" is the RMS over
the reach of what the cuffs exerted minus what the model expected.

## What bends the healthy subject's coupling

"""
OTHER = """
## Other built-in synergies

Each preset or synergy practised and with a complete device model. "Held
exactly" is the ideal reach of `reachability.identifiability`: the runner-up
pairs of a reach that holds the synergy exactly, or why none does.
"""
MISSED_TEXT = """
## The synergies a practised subject misses, with one source of dispersion off at a time

The subject's own joints (the arm's 100 Hz traces over the reaching phase, no
encoder) in the last column.
"""
PATIENT_TEXT = """
## The patient

Each of the patient preset's differences from the healthy one undone alone.
"""


def main():
    t0 = time.perf_counter()
    jaxenv.enable_compilation_cache()
    plant = plant_lib.build_plant()
    engine = batch.Engine(plant, SimConfig(duration=2.0), log=None)
    page = io.StringIO()
    w = page.write
    w(INTRO)
    w(
        "| ablation (healthy subject, mode 1) | most linear pair (r2) | q2-q4 r2 pooled | "
        "per pointing | q2-q4 slope (built -0.75) | residual of [0 0.75 0 1] | "
        "cuff force [N] | device model error [N m] |\n"
    )
    w("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |\n")
    for label, s_over, p_over, device in ABLATIONS:
        subj = subject.healthy()._replace(**s_over)
        out = mode_1(engine, plant, subj, plant.defaults._replace(**p_over), device=device)
        r = identify_row(out, np.asarray(subj.synergy))
        w(
            f"| {label} | {r['best']} ({r['best_r2']:.3f}) | {r['r2']:.3f} | {r['r2_per']:.3f} | "
            f"{r['slope']:.3f} | {r['residual']:.3f} | {r['cuff_force']:.2f} | "
            f"{r['device_error']:.3f} |\n"
        )
    w(OTHER)
    w(
        "\n| preset | built-in synergy c | c . n at the start | device model | "
        "most linear pair (r2) | built pair r2 | slope (built) | slope error | diverged | "
        "held exactly: runner-up (r2) |\n"
    )
    w("| --- | --- | ---: | --- | --- | ---: | ---: | ---: | ---: | --- |\n")
    n = start_null_direction(plant)
    cases = [("patient", subject.patient())] + [
        ("healthy", subject.healthy()._replace(synergy=np.asarray(c, float))) for c in SYNERGIES
    ]
    for name, subj in cases:
        c = np.asarray(subj.synergy, float)
        for device in (PRACTISED, COMPLETE):
            out = mode_1(engine, plant, subj, plant.defaults, device=device)
            r = identify_row(out, c)
            what = "complete" if device == COMPLETE else f"practised {device}"
            w(
                f"| {name} | {c.tolist()} | {c @ n / np.linalg.norm(c):+.2f} | {what} | "
                f"{r['best']} ({r['best_r2']:.3f}) | {r['r2']:.3f} | {r['slope']:.3f} "
                f"({r['built_slope']:.3f}) | {r['slope_err']:.1%} | {r['diverged']}/{POINTINGS} | "
                f"{held_exactly(subj)} |\n"
            )
    w(MISSED_TEXT)
    missed_table(engine, plant, w)
    w(PATIENT_TEXT)
    patient_table(engine, plant, w)
    title = "Does the simulated person show the coordination it is given?"
    docpage.write("subject_ablation.py", title, [page.getvalue()], t0)


# The synergies the pair ranking misses, with one source of dispersion off at a time.
# The last four: the family's identifiable synergies that it misses
# (docs/synergy_map.md): q1-q2 -0.25, q1-q4 -1.5 (one pointing diverges), q2-q3 +2
# and +3.
MISSED = [
    [0, 1.2, 0, 1],
    [1, 0, 0, 0.5],
    [0, 1, -1, 0],
    [1, 0, 0, -0.8],
    [0.25, 1, 0, 0],
    [1.5, 0, 0, 1],
    [0, -2, 1, 0],
    [0, -3, 1, 0],
]
MISSED_ABLATIONS = [
    ("default", {}, {}, PRACTISED),
    ("a complete device model", {}, {}, COMPLETE),
    ("and no motor noise", {"noise_sd": 0.0, "noise_floor": 0.0}, {}, COMPLETE),
    ("and no noise or trial variability", QUIET, {}, COMPLETE),
    ("and no exo effects", QUIET, EXO_OFF, COMPLETE),
    ("and cuffs 20 kN/m", QUIET, EXO_OFF | STIFF_CUFFS, COMPLETE),
]


def missed_table(engine, plant, w):
    w(
        "\n| built-in synergy c | ablation | built pair r2 | slope (built) | "
        "most linear pairs (r2) | the arm's own slope, most linear pair |\n"
    )
    w("| --- | --- | ---: | ---: | --- | --- |\n")
    for c in MISSED:
        c = np.asarray(c, float)
        for label, s_over, p_over, device in MISSED_ABLATIONS:
            subj = subject.healthy()._replace(synergy=c, **s_over)
            out = mode_1(engine, plant, subj, plant.defaults._replace(**p_over), device=device)
            r = identify_row(out, c)
            cov = metrics.velocity_covariance(metrics.pooled(out.sums))
            top = sorted(identify.pairwise(cov), key=lambda p: -p["r2"])[:2]
            tops = ", ".join("q{}-q{} ({:.3f})".format(*p["pair"], p["r2"]) for p in top)
            arm = arm_identification(out, c, engine.cfg.decimation * plant.dt)
            w(
                f"| {c.tolist()} | {label} | {r['r2']:.3f} | {r['slope']:.3f} "
                f"({r['built_slope']:.3f}) | {tops} | {arm['arm_slope']:.3f}, {arm['arm_best']} |\n"
            )


# What in the patient preset hides its synergy: each of its differences from the
# healthy preset undone alone.
PATIENT_ABLATIONS = [
    ("the patient preset", ()),
    ("motor noise as healthy", ("noise_sd",)),
    ("trial-to-trial variability as healthy", ("duration_cv", "aim_sd")),
    ("hand reflex as healthy", ("hand_stiffness", "hand_damping")),
    ("synergy reflex as healthy", ("synergy_stiffness", "synergy_damping")),
    ("movement time as healthy", ("movement_time",)),
]


def patient_table(engine, plant, w):
    w(
        "\n| patient, mode 1 | most linear pair (r2) | q1-q4 r2 | slope (built 1.25) | "
        "the arm's own slope, most linear pair |\n"
    )
    w("| --- | --- | ---: | ---: | --- |\n")
    healthy, c = subject.healthy(), np.asarray(subject.patient().synergy, float)
    for label, keys in PATIENT_ABLATIONS:
        subj = subject.patient()._replace(**{k: getattr(healthy, k) for k in keys})
        out = mode_1(engine, plant, subj, plant.defaults)
        r = identify_row(out, c)
        arm = arm_identification(out, c, engine.cfg.decimation * plant.dt)
        w(
            f"| {label} | {r['best']} ({r['best_r2']:.3f}) | {r['r2']:.3f} | {r['slope']:.3f} | "
            f"{arm['arm_slope']:.3f}, {arm['arm_best']} |\n"
        )


def held_exactly(subj):
    """The runner-up pair of the reach that holds the synergy exactly, or why none does."""
    ident = reachability.identifiability(subj, subject.PAPER_TARGET)
    if ident["reason"]:
        return ident["reason"]
    pairs = ", ".join("q{}-q{}".format(*p) for p in ident["runner_up"])
    return f"{pairs} ({ident['runner_up_r2']:.3f})"


def start_null_direction(plant):
    s = subject.healthy()
    q0 = dynamics.initial_qpos(plant, s.start_posture, s.start_posture)
    d = dynamics.evaluate(plant, plant.model, q0, plant.data.qvel)
    return np.asarray(subject.null_direction(dynamics.site_jacobian(plant, d, "arm_pointer")))


if __name__ == "__main__":
    main()

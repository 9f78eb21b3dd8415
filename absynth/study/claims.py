"""The seed's claims (section III-C) as tests on the simulated protocol, with verdicts.

Every threshold is stated here, before the data, and printed beside its verdict.
"""

import numpy as np

from absynth.sim import metrics
from absynth.sim import subject as subj
from absynth.study import identify

HEALTHY_C = subj.PAPER_NATURAL_SYNERGY[None].tolist()
# Thresholds of the verdicts: stated here, used by the code, printed in claims.md.
SIGNIFICANCE = 0.05  # paired tests
ROUGHLY_UNCHANGED = 0.25  # |slope change| / (|slope| + 0.1) for the other joint pairs
SIMILAR_FORCE = 0.15  # relative difference of the mean cuff force
SMALL_POWER = 0.25  # mode 2's |power| against mode 3's
CLEAR_REDUCTION = 0.5  # mode 4's |power| against mode 3's
HAND_SPEED_CHANGE = 0.10  # relative change of the peak hand speed
HAND_PATH_DEV = 0.01  # m: RMS deviation from the transparent path


def _paired(a, b):
    """Wilcoxon signed-rank p-value of a paired difference (1.0 when no difference)."""
    from scipy import stats

    d = np.asarray(a, float) - np.asarray(b, float)
    d = d[np.isfinite(d)]
    if d.size < 2 or np.allclose(d, 0):
        return 1.0
    return float(stats.wilcoxon(d).pvalue)


def _slope_r2(cov, pair):
    i, j = pair[0] - 1, pair[1] - 1
    slope = cov[i, j] / cov[i, i]
    return float(slope), float(cov[i, j] ** 2 / (cov[i, i] * cov[j, j]))


def claims(protocol, values, covs, per_pointing, best, subject_name):
    """Each claim of the seed's section III-C, the numbers, the test, the verdict."""
    v = values
    pair = tuple(best["pair"])
    out = []

    def add(claim, numbers, test, verdict):
        out.append(
            {
                "claim": claim,
                "numbers": numbers,
                "test": test,
                "verdict": "reproduced" if verdict else "not reproduced",
            }
        )

    s1, r1 = _slope_r2(covs["mode 1"], pair)
    s2, r2 = _slope_r2(covs["mode 2"], pair)
    per1 = _pair_r2(per_pointing["mode 1"], pair)
    per2 = _pair_r2(per_pointing["mode 2"], pair)
    p = _paired(per2, per1)
    add(
        f"mode 2 makes the chosen coupling (q{pair[0]}-q{pair[1]}) linear, with very little "
        "dispersion",
        f"r2 {r1:.3f} (mode 1) -> {r2:.3f} (mode 2); residual of the identified C "
        f"{np.nanmean(v['mode 1']['constraint_residual']):.3f} -> "
        f"{np.nanmean(v['mode 2']['constraint_residual']):.3f}",
        f"pooled r2 rises and the per-pointing r2 rises (Wilcoxon signed-rank, p = {p:.3g} "
        f"< {SIGNIFICANCE})",
        r2 > r1 and p < SIGNIFICANCE,
    )

    changes = []
    for other in identify.PAIRS:
        q = (other[0] + 1, other[1] + 1)
        if q == pair:
            continue
        a, _ = _slope_r2(covs["mode 1"], q)
        b, _ = _slope_r2(covs["mode 2"], q)
        changes.append((q, a, b, abs(b - a) / (abs(a) + 0.1)))
    worst = max(changes, key=lambda c: c[3])
    add(
        "in mode 2 the other 2-by-2 velocity maps are roughly unchanged",
        "slopes mode 1 -> 2: "
        + ", ".join(f"q{q[0]}-q{q[1]} {a:.2f} -> {b:.2f}" for q, a, b, _ in changes),
        f"every other pair's slope changes by < {ROUGHLY_UNCHANGED:.0%} of (|slope| + 0.1); "
        f"largest: q{worst[0][0]}-q{worst[0][1]}, {worst[3]:.0%}",
        worst[3] < ROUGHLY_UNCHANGED,
    )

    f = {m: np.nanmean(v[m]["cuff_force_upper"]) + np.nanmean(v[m]["cuff_force_wrist"]) for m in v}
    per = {m: v[m]["cuff_force_upper"] + v[m]["cuff_force_wrist"] for m in v}
    p3 = _paired(per["mode 3"], per["mode 2"])
    add(
        "the exo applies larger interaction forces to impose the non-natural coupling (mode 3)"
        if subject_name != "patient"
        else "the exo applies larger interaction forces to impose the healthy coupling on the "
        "patient (mode 3)",
        f"mean cuff force, upper + wrist: mode 1 {f['mode 1']:.2f} N, mode 2 "
        f"{f['mode 2']:.2f} N, mode 3 {f['mode 3']:.2f} N",
        f"mode 3 > mode 2 per pointing (Wilcoxon, p = {p3:.3g} < {SIGNIFICANCE})",
        f["mode 3"] > f["mode 2"] and p3 < SIGNIFICANCE,
    )
    rel = abs(f["mode 2"] - f["mode 1"]) / f["mode 1"]
    add(
        "force levels are similar in mode 1 and mode 2",
        f"{f['mode 1']:.2f} N vs {f['mode 2']:.2f} N ({rel:.1%} apart)",
        f"relative difference < {SIMILAR_FORCE:.0%}",
        rel < SIMILAR_FORCE,
    )

    power = {m: np.nanmean(v[m]["mean_power"]) for m in v}
    add(
        "the controller's power is null in mode 1",
        f"mean power {power['mode 1']:.3g} W (every pointing: "
        f"max |P| = {np.nanmax(np.abs(v['mode 1']['mean_power'])):.3g} W)",
        "exactly 0 (tau_c = 0 when k = 0)",
        np.all(v["mode 1"]["mean_power"] == 0),
    )
    add(
        "the power is small in mode 2 (the natural coupling)",
        f"mode 2 {power['mode 2']:.3g} W, mode 3 {power['mode 3']:.3g} W",
        f"|P2| < {SMALL_POWER:.0%} of |P3|",
        abs(power["mode 2"]) < SMALL_POWER * abs(power["mode 3"]),
    )
    p4 = _paired(np.abs(v["mode 4"]["mean_power"]), np.abs(v["mode 3"]["mean_power"]))
    add(
        "eps = 0.8 clearly reduces the dissipated power (mode 4 against mode 3)",
        f"mode 3 {power['mode 3']:.3g} W, mode 4 {power['mode 4']:.3g} W "
        f"(energy {np.nanmean(v['mode 3']['energy']):.3g} J -> "
        f"{np.nanmean(v['mode 4']['energy']):.3g} J)",
        f"|P4| < {CLEAR_REDUCTION:.0%} of |P3| and lower per pointing (Wilcoxon, p = {p4:.3g})",
        abs(power["mode 4"]) < CLEAR_REDUCTION * abs(power["mode 3"]) and p4 < SIGNIFICANCE,
    )

    speeds = {m: np.nanmean(v[m]["peak_hand_speed"]) for m in v}
    worst_speed = max(
        (abs(speeds[m] - speeds["mode 1"]) / speeds["mode 1"], m) for m in v if m != "mode 1"
    )
    add(
        "the hand (wrist) speed is not significantly modified across modes",
        "peak hand speed: " + ", ".join(f"{m} {speeds[m]:.3f} m/s" for m in v),
        f"every mode within {HAND_SPEED_CHANGE:.0%} of mode 1 (largest: {worst_speed[1]}, "
        f"{worst_speed[0]:.1%}); an effect size, since paired simulations make any change "
        "'significant'",
        worst_speed[0] < HAND_SPEED_CHANGE,
    )
    devs = {m: np.nanmean(v[m]["hand_path_dev_rms"]) for m in v if m != "mode 1"}
    worst_dev = max((d, m) for m, d in devs.items())
    add(
        "the hand (wrist) path is not significantly modified across modes",
        "RMS deviation from the transparent path: "
        + ", ".join(f"{m} {d * 1000:.1f} mm" for m, d in devs.items()),
        f"every mode's mean RMS deviation < {HAND_PATH_DEV * 1000:.0f} mm (largest: "
        f"{worst_dev[1]}, {worst_dev[0] * 1000:.1f} mm)",
        worst_dev[0] < HAND_PATH_DEV,
    )
    return out


def _pair_r2(covs, pair):
    i, j = pair[0] - 1, pair[1] - 1
    return covs[:, i, j] ** 2 / (covs[:, i, i] * covs[:, j, j])


def patient_predictions(protocol, values, covs, outs) -> str:
    """What the simulation predicts of a healthy C imposed on the patient (no verdicts)."""
    lines = [
        "",
        "## Predictions for the patient (the seed's future work)",
        "",
        "How far each mode moves the patient toward the healthy coordination: the residual "
        "of the healthy C = [0 0.75 0 1], the healthy pair q2-q4 (healthy slope -0.75) "
        "and the preset's pathological pair q1-q4 (slope 1.25 by construction), pooled "
        "over the pointings.",
        "",
        "| mode | residual of healthy C | q2-q4 slope | q2-q4 r2 | q1-q4 slope | q1-q4 r2 | "
        "hand path dev [mm] | cuff force upper + wrist [N] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, *_ in protocol:
        healthy = np.nanmean(metrics.constraint_residual_of(HEALTHY_C, outs[name].sums))
        s24, r24 = _slope_r2(covs[name], (2, 4))
        s14, r14 = _slope_r2(covs[name], (1, 4))
        v = values[name]
        force = np.nanmean(v["cuff_force_upper"]) + np.nanmean(v["cuff_force_wrist"])
        lines.append(
            f"| {name} | {healthy:.3f} | {s24:.3f} | {r24:.3f} | {s14:.3f} | "
            f"{r14:.3f} | {np.nanmean(v['hand_path_dev_rms']) * 1000:.1f} | "
            f"{force:.2f} |"
        )
    return "\n".join(lines) + "\n"


def claims_markdown(table, protocol, ident, subject_name, n) -> str:
    best = ident["most_linear_pair"]
    lines = [
        f"# The seed's claims, in silico ({subject_name} subject, {n} pointings per mode)",
        "",
        "Every verdict below is computed from the simulated numbers by `absynth paper` "
        "(absynth/paper.py, `claims`), with the thresholds printed in the test column.",
        "",
        "## Identification (mode 1, transparent)",
        "",
        "| pair | slope | r2 |",
        "| --- | ---: | ---: |",
    ]
    for pr in ident["pairwise_mode_1"]:
        lines.append(f"| q{pr['pair'][0]}-q{pr['pair'][1]} | {pr['slope']:.3f} | {pr['r2']:.3f} |")
    c = np.round(best["C"], 3).tolist()
    pca = np.round(ident["pca_C"], 3).tolist()
    lines += [
        "",
        f"Most linear pair: q{best['pair'][0]}-q{best['pair'][1]}, C = {c} "
        f"(the seed found q2-q4, C = [0 0.75 0 1]). PCA (smallest-variance direction of "
        f"the joint velocity, {ident['pca_unexplained_share'][0]:.1%} of the variance): "
        f"C = {pca}.",
        "",
        "## Modes",
        "",
        "| mode | what | k | eps | C |",
        "| --- | --- | ---: | ---: | --- |",
    ]
    for name, what, k, eps, C in protocol:
        lines.append(
            f"| {name} | {what} | {k:g} | {eps:g} | {np.round(np.asarray(C, float), 3).tolist()} |"
        )
    lines += [
        "",
        "## Claims",
        "",
        "| claim (seed, section III-C) | simulated | test | verdict |",
        "| --- | --- | --- | --- |",
    ]
    for row in table:
        lines.append(
            f"| {row['claim']} | {row['numbers']} | {row['test']} | **{row['verdict']}** |"
        )
    return "\n".join(lines) + "\n"

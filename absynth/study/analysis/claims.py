"""Claims as tests on a simulated protocol, with verdicts; what each check computes.

An experiment file (``absynth.study.config.experiment_file``) lists its claims, each with a
``check`` of ``CHECKS``, the check's parameters (blocks, metric, threshold) and a
kind, all fixed before the run:

* ``test``: a published claim tested on the simulation: "reproduced",
  "differs from the source" or "not testable" (too few pointings). Only tests
  are counted in the summary.
* ``prediction``: beyond the source, written down before the run: "holds" or
  "does not hold".
* ``calibration``: a default was calibrated to this result, so it tests the
  calibration, not the model: "calibrated" or "misses its calibration", listed
  apart with what it calibrates.
* ``by construction``: follows from the controller's algebra whatever the
  subject does: "by construction", listed apart with the reason ("violated: a
  bug" if its numbers ever say otherwise).

A directional claim needs the 95 % confidence interval of its paired effect on
the claimed side (and, where the source's word is "clearly" or "larger", a
stated size); an "unchanged" claim is an equivalence test (TOST) with its
margin; a shift is signed (toward the imposed C, away from it, or none) by the
interval of its difference from the baseline block.

In this module, in order: ``Protocol`` (what the claims are computed from); the
checks, one function each, and ``CHECKS`` with their parameters; ``claims``,
which runs a file's claims; then the Markdown of ``claims.md``.
"""

from typing import NamedTuple

import numpy as np

from absynth.sim import metrics
from absynth.sim import subject as subj
from absynth.study.analysis import identify, stats

HEALTHY_C = subj.PAPER_NATURAL_SYNERGY[None].tolist()

REPRODUCED, DIFFERS, UNTESTABLE = "reproduced", "differs from the source", "not testable"
HOLDS, FAILS = "holds", "does not hold"
CALIBRATED, MISSES, BY_CONSTRUCTION = "calibrated", "misses its calibration", "by construction"
VIOLATED = "violated: a bug"  # a by-construction identity that fails says the code is wrong
COUNTED = ("test", "prediction")  # the kinds whose verdicts can fail on the physics
DIRECTIONS = ("toward C", "away from C", "none")


class Protocol(NamedTuple):
    """What the claims are computed from (every array over the pointings)."""

    modes: list  # (name, description, k, eps, C) per paired block
    values: dict  # mode -> metric -> (n,) per pointing
    covs: dict  # mode -> (4, 4) pooled joint-velocity covariance
    per_pointing: dict  # mode -> (n, 4, 4) covariance of each pointing
    identified: dict  # the identifying block's most linear pair (identify.most_linear_pair)
    built_in: np.ndarray | None  # (4,) the subject's own synergy row (None: subjects differ)
    # (mode, of) -> (n,) residual in paired block ``mode`` of paired block ``of``'s C
    residual_of: dict
    subject: str
    imposed: str = "mode 3"  # the block whose C the shifts measure
    # reachability.identifiability of the built-in synergy at the target, or None
    identifiability: dict | None = None
    unit: str = "pointing"  # what the arrays run over: pointings, or subject means
    # mode -> variability.ucm(...)["reach"]: R_V with its interval, or None (not computed)
    ucm: dict | None = None
    # learning.nc's curves (trial, or subject x trial): shifts of blocks of trials
    curves: object = None
    target_sets: dict | None = None  # name -> (n, 3) offsets [m]

    def C_of(self, mode):
        return np.asarray(next(m[4] for m in self.modes if m[0] == mode), float)


def slope_r2(cov, pair):
    """Regression of qdot_j on qdot_i (1-based pair) from covariances (..., 4, 4)."""
    i, j = pair[0] - 1, pair[1] - 1
    cov = np.asarray(cov, float)
    return cov[..., i, j] / cov[..., i, i], cov[..., i, j] ** 2 / (cov[..., i, i] * cov[..., j, j])


def _two_joint(c):
    """The pair (1-based) and slope of a two-joint coupling row, else None."""
    c = np.asarray(c, float)
    nz = np.flatnonzero(np.abs(c) > 1e-12)
    if len(nz) != 2:
        return None
    i, j = nz
    return (int(i) + 1, int(j) + 1), float(-c[i] / c[j])


def identifiability_text(ident: dict) -> str:
    """``reachability.identifiability`` in words: what the pair ranking can resolve here."""
    pairs = " and ".join(f"q{i}-q{j}" for i, j in ident["runner_up"])
    return (
        f"held exactly, this reach leaves the runner-up {pairs} at r2 "
        f"{ident['runner_up_r2']:.3f}: dispersion that costs the pair more than "
        f"{ident['margin']:.3f} of r2 (and leaves them as they are) makes one of them the "
        "most linear"
    )


# --- the checks: each (p, claim) -> (numbers, test, ok, testable) --------------------


def identifies(p, c):
    """The identifying block's most linear pair is ``pair`` (or the subject's built-in
    coupling), its pooled slope within ``tolerance`` of ``slope``."""
    pair = tuple(p.identified["pair"])
    block = c["block"]
    if c["pair"] == "built-in":
        built = None if p.built_in is None else _two_joint(p.built_in)
        if built is None:
            return (
                "the subjects' built-in couplings differ (or join more than two joints): "
                "see the share of subjects",
                "-",
                False,
                False,
            )
        ref_pair, ref_slope = built
    else:
        ref_pair, ref_slope = tuple(c["pair"]), float(c["slope"])
    slopes, _ = slope_r2(p.per_pointing[block], ref_pair)
    e = stats.mean_interval(slopes)
    best_slope, _ = slope_r2(p.covs[block], ref_pair)
    tol = c["tolerance"]
    ok = pair == ref_pair and abs(best_slope - ref_slope) <= tol * abs(ref_slope)
    held = ""
    if c["pair"] == "built-in" and p.identifiability and p.identifiability["margin"] is not None:
        held = "; " + identifiability_text(p.identifiability)
    numbers = (
        f"most linear pair q{pair[0]}-q{pair[1]} (r2 {p.identified['r2']:.3f}); "
        f"q{ref_pair[0]}-q{ref_pair[1]} slope pooled {best_slope:.3f}, per {p.unit} "
        f"{e.text()}{held}"
    )
    test = (
        f"the most linear pair is q{ref_pair[0]}-q{ref_pair[1]} and its pooled slope is within "
        f"{tol:.0%} of {ref_slope:.3g}"
    )
    return numbers, test, ok, True


def variance_structure(p, c):
    """Across the pointings the joints vary more along the uncontrolled manifold than
    across it: R_V's interval above ``ratio`` (Scholz & Schoener 1999)."""
    u = (p.ucm or {}).get(c["block"])
    if u is None:
        return "not computed", "-", False, False
    testable = u["low"] is not None and np.isfinite(u["low"])
    over = "pointings (bootstrap)" if p.unit == "pointing" else "subjects (t)"

    def num(x):
        return "-" if x is None else f"{x:.3g}"

    others = ", ".join(f"{m} {num(v['r_v'])}" for m, v in p.ucm.items() if m != c["block"])
    numbers = (
        f"R_V = V_UCM / V_ORT per degree of freedom {num(u['r_v'])} [{num(u['low'])}, "
        f"{num(u['high'])}] over {u['n']} {over}; V_UCM {u['v_ucm']:.3g}, V_ORT "
        f"{u['v_ort']:.3g} rad2, 10-100 % of the reach; R_V in the other modes: {others}"
    )
    test = f"the {stats.CONFIDENCE:.0%} interval of R_V lies above {c['ratio']:g}"
    return numbers, test, testable and u["low"] > c["ratio"], testable


def more_linear(p, c):
    """The identified pair's r2 rises from ``baseline`` to ``block``."""
    pair = tuple(p.identified["pair"])
    _, r1 = slope_r2(p.per_pointing[c["baseline"]], pair)
    _, r2 = slope_r2(p.per_pointing[c["block"]], pair)
    e = stats.paired(r1, r2)
    numbers = (
        f"q{pair[0]}-q{pair[1]} per-{p.unit} r2 {np.mean(r1):.3f} -> {np.mean(r2):.3f}, "
        f"change {e.text()}"
    )
    test = f"the {stats.CONFIDENCE:.0%} interval of the r2 change lies above 0"
    return numbers, test, e.testable and e.low > 0, e.testable


def other_pairs_unchanged(p, c):
    """Every other pair's slope is equivalent between ``baseline`` and ``block`` (TOST,
    margin ``margin`` of |baseline slope| + 0.1)."""
    pair = tuple(p.identified["pair"])
    worst, all_ok, testable = None, True, True
    for i, j in identify.PAIRS:
        q = (i + 1, j + 1)
        if q == pair:
            continue
        s1, _ = slope_r2(p.per_pointing[c["baseline"]], q)
        s2, _ = slope_r2(p.per_pointing[c["block"]], q)
        margin = c["margin"] * (abs(np.mean(s1)) + 0.1)
        ok, e = stats.tost(s1, s2, margin)
        all_ok &= ok
        testable &= e.testable
        size = max(abs(e.low), abs(e.high)) / margin if e.testable else np.inf
        if worst is None or size > worst[1]:
            worst = (q, size, e, margin)
    q, _, e, margin = worst
    numbers = (
        f"least equivalent: q{q[0]}-q{q[1]} slope change, 90 % interval [{e.low:.3g}, "
        f"{e.high:.3g}] against +-{margin:.3g}"
    )
    test = (
        f"TOST: every other pair's slope change within +-{c['margin']:.0%} of "
        "(|baseline slope| + 0.1)"
    )
    return numbers, test, all_ok, testable


def _metric(p, mode, name):
    v = p.values[mode]
    if name == "cuff_force":  # upper + wrist
        return np.asarray(v["cuff_force_upper"], float) + np.asarray(v["cuff_force_wrist"], float)
    if name == "abs_power":
        return np.abs(np.asarray(v["mean_power"], float))
    if name == "residual_imposed":
        return np.asarray(p.residual_of[(mode, p.imposed)], float)
    return np.asarray(v[name], float)


def _unit(name):
    return {"cuff_force": "N", "abs_power": "W", "residual_imposed": "-"}.get(
        name, metrics.METRICS[name].unit if name in metrics.METRICS else "-"
    )


def larger(p, c):
    """``metric`` in ``block`` exceeds ``baseline``'s by more than ``share`` of it."""
    a, b = _metric(p, c["baseline"], c["metric"]), _metric(p, c["block"], c["metric"])
    e = stats.paired(a, b)
    u = _unit(c["metric"])
    numbers = (
        f"{c['metric']}: {c['baseline']} {np.mean(a):.3g} {u}, {c['block']} {np.mean(b):.3g} {u}; "
        f"{c['block']} - {c['baseline']} {e.text(u)}"
    )
    test = (
        f"the {stats.CONFIDENCE:.0%} interval lies above {c['share']:.0%} of {c['baseline']}'s mean"
    )
    return numbers, test, e.testable and e.low > c["share"] * np.mean(a), e.testable


def smaller(p, c):
    """``metric`` in ``block`` is under ``share`` of ``baseline``'s, the fall's interval
    above 0."""
    a, b = _metric(p, c["baseline"], c["metric"]), _metric(p, c["block"], c["metric"])
    e = stats.paired(b, a)  # the fall
    u = _unit(c["metric"])
    ratio = np.mean(b) / np.mean(a)
    numbers = (
        f"{c['metric']}: {c['baseline']} {np.mean(a):.3g} {u}, {c['block']} {np.mean(b):.3g} {u} "
        f"(ratio {ratio:.2f}); fall {e.text(u)}"
    )
    test = f"{c['block']} < {c['share']:.0%} of {c['baseline']} and the fall's interval above 0"
    return numbers, test, e.testable and e.low > 0 and ratio < c["share"], e.testable


def zero(p, c):
    """``metric`` is exactly 0 in ``block`` (a field that is off)."""
    x = _metric(p, c["block"], c["metric"])
    return (
        f"max |{c['metric']}| over the {p.unit}s {np.max(np.abs(x)):.3g}",
        "= 0",
        bool(np.all(x == 0)),
        True,
    )


def unchanged(p, c):
    """``metric`` in every paired block (or ``blocks``) is equivalent to ``baseline``'s
    (TOST, margin ``margin`` of its mean)."""
    name, base = c["metric"], c["baseline"]
    x1 = _metric(p, base, name)
    others = c.get("blocks") or [m[0] for m in p.modes if m[0] != base]
    worst, all_ok, testable = None, True, True
    margin = c["margin"] * abs(np.mean(x1))
    for m in others:
        ok, e = stats.tost(x1, _metric(p, m, name), margin)
        all_ok &= ok
        testable &= e.testable
        size = max(abs(e.low), abs(e.high)) if e.testable else np.inf
        if worst is None or size > worst[1]:
            worst = (m, size, e)
    m, _, e = worst
    u = _unit(name)
    numbers = (
        f"{name} {base} {np.mean(x1):.3g} {u}; "
        + ", ".join(f"{o} {np.mean(_metric(p, o, name)) - np.mean(x1):+.3g}" for o in others)
        + f"; least equivalent {m}, 90 % interval [{e.low:.3g}, {e.high:.3g}] {u}"
    )
    test = f"TOST: every block within +-{c['margin']:.0%} of {base}'s mean (+-{margin:.3g} {u})"
    return numbers, test, all_ok, testable


def below(p, c):
    """``metric``'s upper bound is under ``threshold`` in every paired block (or
    ``blocks``)."""
    name = c["metric"]
    base = c.get("baseline")
    others = c.get("blocks") or [m[0] for m in p.modes if m[0] != base]
    devs = {m: stats.mean_interval(_metric(p, m, name)) for m in others}
    worst = max(devs, key=lambda k: devs[k].high if devs[k].testable else np.inf)
    u = _unit(name)
    scale, shown = (1e3, "mm") if u == "m" else (1.0, u)
    numbers = (
        ", ".join(f"{k} {d.mean * scale:.3g} {shown}" for k, d in devs.items())
        + f"; largest upper bound {worst}, {devs[worst].high * scale:.3g} {shown}"
    )
    test = f"every block's {stats.CONFIDENCE:.0%} upper bound < {c['threshold'] * scale:g} {shown}"
    ok = all(d.testable and d.high < c["threshold"] for d in devs.values())
    return numbers, test, ok, all(d.testable for d in devs.values())


def imposes(p, c):
    """``block`` removes more than ``reduction`` of ``baseline``'s residual of its C, and
    (a two-joint C) moves that pair's slope at least ``slope_share`` of the way."""
    base, block = c["baseline"], c["block"]
    C = p.C_of(block)
    r1, r3 = (np.asarray(p.residual_of[(m, block)], float) for m in (base, block))
    e3 = stats.paired(r3, r1)  # the reduction, > 0 when the block imposes its C
    target = _two_joint(C[0])
    slope_text, slope_ok = "", True
    share_goal = c.get("slope_share")
    if target is not None and C.shape[0] == 1 and share_goal is not None:
        pair, goal = target
        s1, _ = slope_r2(p.covs[base], pair)
        s3, _ = slope_r2(p.covs[block], pair)
        share = (s3 - s1) / (goal - s1)
        slope_ok = share >= share_goal
        slope_text = (
            f"; q{pair[0]}-q{pair[1]} slope {s1:.3f} -> {s3:.3f}, {share:.0%} of the way to "
            f"{goal:.3g}"
        )
    numbers = (
        f"residual of C = {np.round(C, 3).tolist()}: {np.mean(r1):.3f} ({base}) -> "
        f"{np.mean(r3):.3f} ({block}), reduction {e3.text()}{slope_text}"
    )
    test = f"the reduction's interval lies above {c['reduction']:.0%} of {base}'s residual" + (
        f" and the slope moves >= {share_goal:.0%} of the way" if slope_text else ""
    )
    ok = e3.testable and e3.low > c["reduction"] * np.mean(r1) and slope_ok
    return numbers, test, ok, e3.testable


def keeps_imposition(p, c):
    """``block`` (same C as ``against``) gives back less than ``gives_back`` of
    ``against``'s reduction of ``baseline``'s residual (upper bound)."""
    r1, r3, r4 = (
        np.asarray(p.residual_of[(m, c["against"])], float)
        for m in (c["baseline"], c["against"], c["block"])
    )
    keeps = stats.paired(r3, r4)  # residual given back (< 0: imposes more)
    allowed = c["gives_back"] * max(np.mean(r1) - np.mean(r3), 0.0)
    numbers = (
        f"residual {c['baseline']} {np.mean(r1):.3f}, {c['against']} {np.mean(r3):.3f}, "
        f"{c['block']} {np.mean(r4):.3f}; {c['block']} - {c['against']} {keeps.text()}"
    )
    test = (
        f"{c['block']} gives back < {c['gives_back']:.0%} of {c['against']}'s reduction "
        f"(upper bound < {allowed:.3g})"
    )
    return numbers, test, keeps.testable and keeps.high < allowed, keeps.testable


def _window(curves, block, trials, points):
    """The shift toward C of a block's recorded trials in ``trials`` ([start, stop) of the
    block, None: all), at ``points`` (None: all): (trials,) or (subjects, trials)."""
    sel = (curves.block == block) & curves.recorded
    x = curves.shift_toward_C.where(sel, drop=True)
    idx = np.arange(x.sizes["trial"])
    lo, hi = (0, len(idx)) if trials is None else trials
    keep = (idx >= lo) & (idx < hi)
    if points is not None:
        tg = curves.target.where(sel, drop=True).values
        tg = tg[0] if tg.ndim == 3 else tg  # the same targets for every subject
        keep &= np.any(np.all(np.isclose(tg[:, None, :], points[None], atol=1e-9), -1), -1)
    return np.asarray(x.values)[..., keep]


def shift(p, c):
    """The shift toward the imposed C over a window of ``block``'s trials (at a target set),
    signed by the interval of its difference from ``baseline``'s recorded trials: toward
    C, away from C or none; ``expect`` is the claim's direction."""
    if p.curves is None:
        return "no learning curves", "-", False, False
    points = None if c.get("targets") is None else p.target_sets[c["targets"]]
    w = _window(p.curves, c["block"], c.get("trials"), points)
    b = _window(p.curves, c["baseline"], None, None)
    where = (
        f"{c['block']}"
        + (f" trials {c['trials'][0] + 1}-{c['trials'][1]}" if c.get("trials") else "")
        + (f" at the {c['targets']} targets" if c.get("targets") else "")
    )
    if w.ndim == 2:  # subjects: each subject's mean is one observation, paired
        e = stats.paired(np.nanmean(b, -1), np.nanmean(w, -1))
        over = f"over {e.n} subjects"
    else:
        e = stats.welch(b, w)
        over = f"{np.size(w)} trials against {np.size(b)}"
    direction = direction_of(e)
    numbers = f"{where}: shift toward C {e.text()} ({over}): {direction}"
    test = (
        f"the {stats.CONFIDENCE:.0%} interval of the shift minus {c['baseline']}'s is "
        + {"toward C": "above 0", "away from C": "below 0", "none": "around 0"}[c["expect"]]
        + (f", its mean at least {c['at_least']:g}" if c.get("at_least") is not None else "")
    )
    ok = direction == c["expect"]
    if c.get("at_least") is not None:
        ok &= abs(e.mean) >= c["at_least"]
    return numbers, test, e.testable and ok, e.testable


def direction_of(e) -> str:
    """Toward C, away from C, or none: the side of 0 the effect's interval lies on."""
    if not e.testable:
        return "not testable"
    return "toward C" if e.low > 0 else "away from C" if e.high < 0 else "none"


# name -> (function, required parameters, optional ones); a parameter's kind says how
# it is checked: a paired block, a block of any kind, a number, a metric, ...
CHECKS = {
    "identifies": (
        identifies,
        {"block": "paired", "pair": "pair", "tolerance": "share"},
        {"slope": "number"},
    ),
    "variance_structure": (variance_structure, {"block": "paired", "ratio": "number"}, {}),
    "more_linear": (more_linear, {"baseline": "paired", "block": "paired"}, {}),
    "other_pairs_unchanged": (
        other_pairs_unchanged,
        {"baseline": "paired", "block": "paired", "margin": "share"},
        {},
    ),
    "larger": (
        larger,
        {"metric": "metric", "baseline": "paired", "block": "paired", "share": "share"},
        {},
    ),
    "smaller": (
        smaller,
        {"metric": "metric", "baseline": "paired", "block": "paired", "share": "share"},
        {},
    ),
    "zero": (zero, {"metric": "metric", "block": "paired"}, {}),
    "unchanged": (
        unchanged,
        {"metric": "metric", "baseline": "paired", "margin": "share"},
        {"blocks": "paired list"},
    ),
    "below": (
        below,
        {"metric": "metric", "threshold": "number"},
        {"baseline": "paired", "blocks": "paired list"},
    ),
    "imposes": (
        imposes,
        {"baseline": "paired", "block": "paired", "reduction": "share"},
        {"slope_share": "share"},
    ),
    "keeps_imposition": (
        keeps_imposition,
        {"baseline": "paired", "against": "paired", "block": "paired", "gives_back": "share"},
        {},
    ),
    "shift": (
        shift,
        {"block": "block", "baseline": "paired", "expect": "direction"},
        {"trials": "window", "targets": "target set", "at_least": "share"},
    ),
}
METRIC_WORDS = ("cuff_force", "abs_power", "residual_imposed")


def validate(c: dict, where: str, exp) -> dict:
    """A claim of an experiment file, checked against its blocks (one-line errors)."""
    from absynth.study.config.schema import ConfigError, is_int, is_number, unknown

    check = c.get("check")
    if check not in CHECKS:
        raise ConfigError(unknown(f"{where}.check = {check!r}", list(CHECKS), "check"))
    _, required, optional = CHECKS[check]
    allowed = (
        set(required)
        | set(optional)
        | {"claim", "kind", "check", "provenance", "calibrates", "reason"}
    )
    for key in c:
        if key not in allowed:
            raise ConfigError(unknown(f"{where}.{key}", sorted(allowed)))
    for key in ("claim", "provenance"):
        if not (isinstance(c.get(key), str) and c[key]):
            raise ConfigError(f"{where}.{key}: required, a non-empty string")
    kind = c.get("kind")
    if kind not in ("test", "prediction", "calibration", "by construction"):
        raise ConfigError(
            f"{where}.kind = {kind!r}: one of 'test', 'prediction', 'calibration', "
            "'by construction'"
        )
    if kind == "calibration" and not isinstance(c.get("calibrates"), str):
        raise ConfigError(f"{where}.calibrates: a calibration says which default it calibrates")
    if kind == "by construction" and not isinstance(c.get("reason"), str):
        raise ConfigError(f"{where}.reason: a by-construction row says why it cannot fail")
    paired = [b.name for b in exp.paired]
    names = [b.name for b in exp.blocks]
    for key in required:
        if key not in c:
            raise ConfigError(f"{where}.{key}: required by check {check!r}")
    for key, what in (required | optional).items():
        if key not in c:
            continue
        v = c[key]
        bad = None
        if what == "paired" and v not in paired:
            bad = "a paired block, one of " + ", ".join(map(repr, paired))
        elif what == "paired list" and not (isinstance(v, list) and all(x in paired for x in v)):
            bad = "a list of paired blocks, of " + ", ".join(map(repr, paired))
        elif what == "block" and v not in names:
            bad = "a block, one of " + ", ".join(map(repr, names))
        elif what == "number" and not is_number(v):
            bad = "a number"
        elif what == "share" and not (is_number(v) and v >= 0):
            bad = "a number >= 0 (a share: 0.1 is 10 %)"
        elif what == "pair" and not (
            v == "built-in"
            or (
                isinstance(v, list)
                and len(v) == 2
                and all(is_int(x) and 1 <= x <= 4 for x in v)
                and v[0] < v[1]
            )
        ):
            bad = '"built-in" or two joints [i, j], 1 <= i < j <= 4'
        elif what == "metric" and v not in METRIC_WORDS + metrics.METRIC_NAMES:
            bad = "a metric, one of " + ", ".join(METRIC_WORDS + tuple(metrics.METRIC_NAMES))
        elif what == "direction" and v not in DIRECTIONS:
            bad = "one of " + ", ".join(map(repr, DIRECTIONS))
        elif what == "window" and not (
            isinstance(v, list) and len(v) == 2 and all(is_int(x) for x in v) and 0 <= v[0] < v[1]
        ):
            bad = "[start, stop): trials of the block, 0-based, start < stop"
        elif what == "target set" and v not in exp.target_sets:
            bad = "a target set, one of " + ", ".join(map(repr, exp.target_sets))
        if bad:
            raise ConfigError(f"{where}.{key} = {v!r}: {bad}")
    if check == "identifies" and c["pair"] != "built-in" and "slope" not in c:
        raise ConfigError(f"{where}.slope: required where pair is two joints")
    return dict(c)


def verdict_of(kind, ok, testable) -> str:
    if kind == "by construction":
        return BY_CONSTRUCTION if ok or not testable else VIOLATED
    if not testable:
        return UNTESTABLE
    if kind == "test":
        return REPRODUCED if ok else DIFFERS
    if kind == "prediction":
        return HOLDS if ok else FAILS
    return CALIBRATED if ok else MISSES


def claims(p: Protocol, specs) -> list:
    """Every claim of ``specs``: ``{"claim", "kind", "numbers", "test", "verdict", "ok",
    "provenance", "apart"}`` (``apart``: what a calibration calibrates or why a
    by-construction row cannot fail)."""
    out = []
    for c in specs:
        fn = CHECKS[c["check"]][0]
        numbers, test, ok, testable = fn(p, c)
        out.append(
            {
                "claim": c["claim"],
                "kind": c["kind"],
                "numbers": numbers,
                "test": test,
                "ok": bool(ok) and bool(testable),
                "testable": bool(testable),
                "verdict": verdict_of(c["kind"], ok, testable),
                "provenance": c["provenance"],
                "apart": c.get("calibrates") or c.get("reason") or "",
            }
        )
    return out


def summary_line(table) -> str:
    """Tests only are counted; predictions beside them; the rest listed apart."""
    tests = [c for c in table if c["kind"] == "test"]
    pred = [c for c in table if c["kind"] == "prediction"]
    count = {v: sum(c["verdict"] == v for c in tests) for v in (REPRODUCED, DIFFERS, UNTESTABLE)}
    holds = sum(c["verdict"] == HOLDS for c in pred)
    cal = [c for c in table if c["kind"] == "calibration"]
    built = sum(c["kind"] == "by construction" for c in table)
    differ = "differs" if count[DIFFERS] == 1 else "differ"
    return (
        f"{count[REPRODUCED]} reproduced, {count[DIFFERS]} {differ} from the source, "
        f"{count[UNTESTABLE]} not testable (of {len(tests)} tests); {holds} of {len(pred)} "
        f"predictions hold; listed apart: {len(cal)} calibration"
        + ("s" if len(cal) != 1 else "")
        + f" ({sum(c['verdict'] == CALIBRATED for c in cal)} met), {built} by construction"
    )


def per_mode_table(p: Protocol) -> list:
    """Markdown rows: each paired block's mean (SD) of what the claims are made of."""
    rows = [
        f"| block | residual of its C | residual of {p.imposed}'s C | cuff force [N] | "
        "power, abs. [W] | hand path dev [mm] | peak speed [m/s] | movement time [s] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]

    def ms(x, scale=1.0, digits=3):
        x = np.asarray(x, float) * scale
        sd = np.nanstd(x, ddof=1) if np.sum(np.isfinite(x)) > 1 else np.nan
        return f"{np.nanmean(x):.{digits}f} ({sd:.{digits}f})"

    for name, *_ in p.modes:
        v = p.values[name]
        rows.append(
            f"| {name} | {ms(v['constraint_residual'])} | "
            f"{ms(_metric(p, name, 'residual_imposed'))} | "
            f"{ms(_metric(p, name, 'cuff_force'), digits=2)} | "
            f"{ms(np.abs(v['mean_power']), digits=4)} | "
            f"{ms(v['hand_path_dev_rms'], 1e3, 1)} | {ms(v['peak_hand_speed'])} | "
            f"{ms(v['movement_time'])} |"
        )
    return rows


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
        s24, r24 = slope_r2(covs[name], (2, 4))
        s14, r14 = slope_r2(covs[name], (1, 4))
        v = values[name]
        force = np.nanmean(v["cuff_force_upper"]) + np.nanmean(v["cuff_force_wrist"])
        lines.append(
            f"| {name} | {healthy:.3f} | {s24:.3f} | {r24:.3f} | {s14:.3f} | "
            f"{r14:.3f} | {np.nanmean(v['hand_path_dev_rms']) * 1000:.1f} | "
            f"{force:.2f} |"
        )
    return "\n".join(lines) + "\n"


def limits_markdown(lim: dict) -> list:
    """``identify.limits`` in words: what the pointings can and cannot say."""
    top, second = lim["pair"], lim["runner_up"]
    lo, hi = lim["r2_margin_interval"] or (np.nan, np.nan)
    glo, ghi = lim["eigengap_interval"] or (np.nan, np.nan)
    lines = [
        "| method | identified | margin, with its 95 % bootstrap interval | verdict |",
        "| --- | --- | --- | --- |",
        f"| most linear pair (the seed's) | q{top['pair'][0]}-q{top['pair'][1]}, slope "
        f"{top['slope']:.3f}, r2 {top['r2']:.3f} | r2 over the runner-up "
        f"q{second['pair'][0]}-q{second['pair'][1]}: {lim['r2_margin']:.3f} [{lo:.3f}, "
        f"{hi:.3f}]; top in {lim['p_top']:.0%} of resamples | {lim['pair_verdict']} |",
        f"| PCA (smallest-variance direction) | c = {np.round(lim['pca_c'], 3).tolist()} | "
        f"eigengap {lim['eigengap']:.2f} [{glo:.2f}, {ghi:.2f}]; 95 % of resamples within "
        f"{lim['pca_angle_95_deg']:.1f} deg | {lim['pca_verdict']} |",
    ]
    reg = lim.get("null_regression")
    if reg:
        a = reg["angle_95_deg"]
        ok = a is not None and a < identify.PCA_ANGLE_DEG
        lines.append(
            f"| null-space speed on hand velocity | c = {np.round(reg['c'], 3).tolist()} | "
            f"R2 {reg['r2']:.3f} of the null-space speed over {reg['samples']} samples; 95 % "
            f"of resamples within {a:.1f} deg | "
            + (
                f"c = {np.round(reg['c'], 3).tolist()} within {a:.1f} deg"
                if ok
                else identify.NOT_IDENTIFIABLE
            )
            + " |"
        )
    return lines + [
        "",
        f"Bootstrap: {lim['resamples']} resamples of the {lim['pointings']} pointings. A verdict "
        f'is "{identify.NOT_IDENTIFIABLE}" where the top pair is top in fewer than '
        f"{identify.TOP_PAIR_P:.0%} of resamples, or a fitted synergy (PCA, regression) moves "
        f"more than {identify.PCA_ANGLE_DEG:g} deg in 5 % of them "
        "(absynth/study/analysis/identify.py).",
    ]


def claims_markdown(table, p: Protocol, ident, n, geometry, exp) -> str:
    best = ident["most_linear_pair"]
    first = p.modes[0][0]
    lines = [
        f"# {exp.name}, in silico ({p.subject} subject, {n} pointings per paired block)",
        "",
        f"**{summary_line(table)}.**",
        "",
        f"{_sentence(exp.description)}. Protocol: {exp.source}. Every verdict below is "
        "computed from the simulated numbers (absynth/study/analysis/claims.py) with the claims "
        "of the "
        f"experiment file ({experiment_file(exp)}), their thresholds fixed before the run: "
        "effects are paired "
        f"differences over the pointings with {stats.CONFIDENCE:.0%} intervals (t) and "
        "Wilcoxon p; 'unchanged' claims are TOST equivalence tests; shifts are signed by "
        "their interval. Only tests are counted; calibrations and by-construction rows "
        "are listed apart.",
        "",
        f"## Identification ({first}, transparent)",
        "",
        "| pair | slope | r2 |",
        "| --- | ---: | ---: |",
    ]
    for pr in ident["pairwise_mode_1"]:
        lines.append(f"| q{pr['pair'][0]}-q{pr['pair'][1]} | {pr['slope']:.3f} | {pr['r2']:.3f} |")
    c = np.round(best["C"], 3).tolist()
    pca = np.round(ident["pca_C"], 3).tolist()
    g = geometry
    feasible = (
        "feasible: a reach that obeys it exactly stays inside the arm's ranges"
        if g["imposed_C_feasible"]
        else f"**not feasible** exactly ({g['imposed_C_reason']}): the field can only approach it"
    )
    ident_built = g.get("built_in_identifiability") or {}
    held = "; " + identifiability_text(ident_built) if ident_built.get("margin") is not None else ""
    lines += (
        [
            "",
            f"Most linear pair: q{best['pair'][0]}-q{best['pair'][1]}, C = {c} "
            f"(the seed found q2-q4, C = [0 0.75 0 1]). PCA (smallest-variance direction of "
            f"the joint velocity, {ident['pca_unexplained_share'][0]:.1%} of the variance): "
            f"C = {pca}. The subject's built-in synergy: c = "
            f"{np.round(g['built_in_synergy'], 3).tolist()} (c . qdot = 0){held}.",
            "",
            "What these pointings can say:",
            "",
        ]
        + limits_markdown(ident["limits"])
        + [
            "",
            "## Geometry",
            "",
            f"Start point {g['start_point_m']} m (world; beside the torso), first target offset "
            f"{g['target_offset_m']} m from it. {p.imposed}'s C = {g['imposed_C']} for this "
            f"subject and target: {feasible}.",
            "",
            "## Blocks",
            "",
            "| block | what | k | eps | C | trials |",
            "| --- | --- | ---: | ---: | --- | --- |",
        ]
    )
    Cs = {m[0]: m[4] for m in p.modes}
    for b in exp.blocks:
        C = Cs.get(b.name, b.C)
        C = C if isinstance(C, str) else np.round(np.asarray(C, float), 3).tolist()
        trials = (
            f"{b.familiarisation} practice + {n} pointings" if b.paired else f"{b.trials}"
        ) + (f", after a rest of {b.rest}" if b.rest else "")
        lines.append(f"| {b.name} | {b.description} | {b.k:g} | {b.eps:g} | {C} | {trials} |")
    lines += ["", "Per paired block, mean (SD) over the pointings:", ""] + per_mode_table(p)
    lines += ["", "## Claims", ""] + claims_table(table)
    lines += apart_table(table)
    return "\n".join(lines) + "\n"


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


def experiment_file(exp) -> str:
    from absynth.study.config import experiment_file

    return experiment_file.shown(exp.path)


def claims_table(table, simulated="simulated", share=False) -> list:
    """Markdown rows of the tests and predictions: claim, kind, numbers, test, verdict."""
    head = ["claim", "kind", simulated, "test (provenance)", "verdict"] + (
        ["share of subjects"] if share else []
    )
    rows = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for row in table:
        if row["kind"] not in COUNTED:
            continue
        rows.append(_row(row, share))
    return rows


def apart_table(table, share=False) -> list:
    """Calibrations and by-construction rows, apart, with what they calibrate or why."""
    apart = [r for r in table if r["kind"] not in COUNTED]
    if not apart:
        return []
    head = ["claim", "kind", "why it is not counted", "simulated", "verdict"] + (
        ["share of subjects"] if share else []
    )
    rows = [
        "",
        "### Listed apart (not counted)",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for r in apart:
        why = ("calibrates " if r["kind"] == "calibration" else "") + r["apart"]
        cells = [r["claim"], r["kind"], why, r["numbers"]]
        cells = [x.replace("|", "\\|") for x in cells] + [f"**{r['verdict']}**"]
        rows.append("| " + " | ".join(cells + ([r["share"]] if share else [])) + " |")
    return rows


def _row(row, share):
    cells = [row[k].replace("|", "\\|") for k in ("claim", "kind", "numbers")]
    cells.append(f"{row['test']} ({row['provenance']})".replace("|", "\\|"))
    cells.append(f"**{row['verdict']}**")
    return "| " + " | ".join(cells + ([row["share"]] if share else [])) + " |"


def learning_markdown(pred: dict, exp) -> str:
    """Beyond the seed: learning across the trials, each block of trials' after-effect."""
    a = pred["after_effects"]
    lines = [
        "",
        "## Learning across trials",
        "",
        "The subject learns with two mechanisms (absynth/sim/learning.py): a model of the "
        "device, error-based, at the two rates of Smith, Ghazizadeh & Shadmehr 2006 "
        "(`learnt`: what it expects along its arm's redundant direction at peak speed "
        "[N m]; 'trials to 90 %' counts the trials to 90 % of the block's own change of "
        "it), and a use-dependent habit that moves its preferred synergy toward the "
        "coordination it performed (Diedrichsen et al. 2010). `shift` is the shift of "
        "the coordination toward the block's C (a transparent block's: the C it names) "
        f"against the mean {a['baseline']} reach: 0 unchanged, 1 C obeyed, negative away "
        "from C.",
        "",
        "| block | trials | learnt first -> last [N m] | trials to 90 % | "
        f"shift first -> last | residual of {exp.imposed}'s C first -> last | "
        "cuff force first -> last [N] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, b in pred.items():
        if name == "after_effects":
            continue
        t90 = b["trials_to_90pct_of_block_change"]
        lines.append(
            f"| {name} | {b['trials']} | {b['learnt_first_N_m']:+.3f} -> "
            f"{b['learnt_last_N_m']:+.3f} | {'-' if t90 is None else t90} | "
            f"{b['shift_first']:+.3f} -> {b['shift_last']:+.3f} | "
            f"{b['residual_imposed_first']:.3f} -> {b['residual_imposed_last']:.3f} | "
            f"{b['cuff_force_first_N']:.2f} -> {b['cuff_force_last_N']:.2f} |"
        )
    if a["blocks"]:
        lines += [
            "",
            f"After-effects, signed (shift toward C = {a['imposed_C']} minus "
            f"{a['baseline']}'s, with its {stats.CONFIDENCE:.0%} interval: toward C where "
            "it lies above 0, away from C below, none where it straddles 0):",
            "",
            "| block | trials | shift minus baseline [95 % interval] | after-effect |",
            "| --- | --- | --- | --- |",
        ]
        for name, windows in a["blocks"].items():
            for w in windows.values():
                ci = "-" if w["low"] is None else f"[{w['low']:+.3f}, {w['high']:+.3f}]"
                lines.append(
                    f"| {name} | {w['trials'][0] + 1}-{w['trials'][1]} | {w['shift']:+.3f} "
                    f"{ci} | {w['direction']} |"
                )
    lines.append("")
    return "\n".join(lines)

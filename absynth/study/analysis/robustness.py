"""How far each verdict survives what the model assumes: ``--models N``'s analysis.

Model 0 is the defaults (the verdict a plain run states); models 1..N are the draws
of ``study/config/models.py``. For every claim, over the drawn models:

* the share of them that give the default model's verdict: at least ``ROBUST`` reads
  "robust"; otherwise "decided by NAME", NAME the drawn assumption that best splits
  the models into those that give the verdict and those that do not, with the value
  at which it flips (a one-split classifier on that assumption, the split with the
  most models on their side; its agreement is stated);
* whether its effect (``checks.EFFECTS``) changes sign inside the ranges;
* Sobol' indices of the effect (SALib, Herman & Usher 2017): with the Sobol'
  sequence design, first-order indices by RBD-FAST (Tarantola et al. 2006; Plischke
  2010), which any sample supports; with Saltelli's design (``--models-design
  saltelli``), first-order and total indices (Saltelli et al. 2010; Jansen 1999);
  each with a bootstrap interval. The largest three are named.
"""

import warnings

import numpy as np

ROBUST = 0.9  # the share of plausible models that must give the default's verdict
MIN_FOR_INDICES = 16  # RBD-FAST's harmonics need this many draws (SALib divides by 0 below)
RESAMPLES = 200
CONFIDENCE = 0.95
TOP = 3


def problem(table) -> dict:
    """SALib's problem of the drawn assumptions (``models.factors``)."""
    return {
        "num_vars": len(table),
        "names": [f["key"] for f in table],
        "bounds": [[f["low"], f["high"]] for f in table],
    }


def indices(prob, X, Y, design, seed) -> dict:
    """``{"S1", "S1_conf", "ST", "ST_conf"}`` (each (D,)) of one effect over the draws;
    NaN where the design or the number of draws cannot give them, or the effect does not
    vary."""
    d = prob["num_vars"]
    nan = np.full(d, np.nan)
    out = {"S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan}
    Y = np.asarray(Y, float)
    if not np.all(np.isfinite(Y)) or np.ptp(Y) == 0:
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if design == "saltelli":
                from SALib.analyze import sobol

                r = sobol.analyze(
                    prob, Y, calc_second_order=False, num_resamples=RESAMPLES,
                    conf_level=CONFIDENCE, seed=seed,
                )  # fmt: skip
                return {k: np.asarray(r[k], float) for k in out}
            if len(Y) < MIN_FOR_INDICES:
                return out
            from SALib.analyze import rbd_fast

            harmonics = max(2, min(10, len(Y) // 8))
            r = rbd_fast.analyze(
                prob, X, Y, M=harmonics, num_resamples=RESAMPLES, conf_level=CONFIDENCE,
                seed=seed,
            )  # fmt: skip
            return out | {"S1": np.asarray(r["S1"], float), "S1_conf": np.asarray(r["S1_conf"])}
        except (ZeroDivisionError, ValueError, FloatingPointError):
            return out


def split(x, same) -> dict:
    """The value of ``x`` that best separates the models that give the verdict (``same``)
    from those that do not: ``{"at", "above", "agreement"}`` (the verdict holds for
    ``x`` above ``at`` when ``above``, else below; ``agreement`` the share of models on
    their side)."""
    x, same = np.asarray(x, float), np.asarray(same, bool)
    order = np.argsort(x)
    xs, ys = x[order], same[order]
    n = len(xs)
    best = {"at": float("nan"), "above": True, "agreement": float(max(ys.mean(), 1 - ys.mean()))}
    # Split between positions i-1 and i: models [0, i) on one side, [i, n) on the other.
    below_true = np.concatenate([[0], np.cumsum(ys)])  # verdict-givers below each cut
    for i in range(1, n):
        if xs[i] == xs[i - 1]:
            continue
        above_true = ys.sum() - below_true[i]
        up = (i - below_true[i] + above_true) / n  # holds above the cut
        down = (below_true[i] + (n - i) - above_true) / n  # holds below it
        for agreement, above in ((up, True), (down, False)):
            if agreement > best["agreement"] + 1e-12:
                best = {"at": float((xs[i] + xs[i - 1]) / 2), "above": above,
                        "agreement": float(agreement)}  # fmt: skip
    return best


def of_claims(per_model, table, X, design, seed, kept=None) -> list:
    """Every claim's robustness. ``per_model``: one claim list (``claims.claims``) per
    model, model 0 the defaults'; ``X`` (N, D) the drawn models' assumptions; ``kept``
    (N,) the plausible ones (``plausible``; default all): the shares, splits and
    first-order indices are over them (Saltelli's indices need his whole design)."""
    prob = problem(table)
    names = [f["key"] for f in table]
    kept = np.ones(len(X), bool) if kept is None else np.asarray(kept, bool)
    default = per_model[0]
    drawn = [m for m, k in zip(per_model[1:], kept) if k]
    X_all, X = X, X[kept]
    out = []
    if not drawn:  # no plausible model was drawn: nothing to say
        return [_unknown(claim, len(names)) for claim in default]
    for c, claim in enumerate(default):
        verdicts = [m[c]["verdict"] for m in drawn]
        same = np.array([v == claim["verdict"] for v in verdicts])
        effect = np.array([m[c]["effect"] for m in drawn], float)
        finite = np.isfinite(effect)
        share = float(same.mean()) if len(same) else float("nan")
        if design == "saltelli":
            every = np.array([m[c]["effect"] for m in per_model[1:]], float)
            si = indices(prob, X_all, every, design, seed)
        else:
            si = indices(prob, X, effect, design, seed)
        rank = np.argsort(-np.nan_to_num(si["S1"], nan=-np.inf))
        top = [
            {"name": names[j], "S1": float(si["S1"][j]), "S1_conf": float(si["S1_conf"][j]),
             "ST": float(si["ST"][j]), "ST_conf": float(si["ST_conf"][j])}
            for j in rank[:TOP] if np.isfinite(si["S1"][j])
        ]  # fmt: skip
        splits = [split(X[:, j], same) for j in range(X.shape[1])]
        j_best = int(np.argmax([s["agreement"] for s in splits]))
        decider = names[j_best] if np.isfinite(splits[j_best]["at"]) else None
        crosses = bool(finite.any() and np.nanmin(effect) < 0 < np.nanmax(effect))
        robust = share >= ROBUST
        out.append(
            {
                "claim": claim["claim"],
                "kind": claim["kind"],
                "verdict": claim["verdict"],
                "same_share": share,
                "robust": robust,
                "label": "robust"
                if robust
                else f"decided by {decider}"
                if decider
                else "not robust",
                "decided_by": None if robust else decider,
                "split": None if robust else splits[j_best],
                "effect_default": claim["effect"],
                "effect_low": float(np.nanmin(effect)) if finite.any() else float("nan"),
                "effect_high": float(np.nanmax(effect)) if finite.any() else float("nan"),
                "effect_changes_sign": crosses,
                "top": top,
                "indices": {k: v.tolist() for k, v in si.items()},
            }
        )
    return out


def _unknown(claim, dims) -> dict:
    nan = float("nan")
    return {
        "claim": claim["claim"], "kind": claim["kind"], "verdict": claim["verdict"],
        "same_share": nan, "robust": False, "label": "no plausible model drawn",
        "decided_by": None, "split": None, "effect_default": claim["effect"],
        "effect_low": nan, "effect_high": nan, "effect_changes_sign": False, "top": [],
        "indices": {k: [nan] * dims for k in ("S1", "S1_conf", "ST", "ST_conf")},
    }  # fmt: skip


def plausible(flagged_first) -> np.ndarray:
    """Which drawn models describe a person at all: none of their subjects' pointings in
    the first, transparent block is unstable, unfinished or diverged. A model whose
    person cannot point in a transparent exo lies outside what its ranges claim to
    describe, whatever each range alone allows (an ensemble conditioned on plausible
    behaviour, as in Beven & Binley 1992's GLUE). ``flagged_first`` (N,) their count."""
    return np.asarray(flagged_first) == 0


def rejected_by(X, kept, table) -> dict | None:
    """The assumption that best separates the implausible models from the kept ones
    (``split``'s), with the value: ``{"name", "at", "above", "agreement"}``; None where
    none was rejected."""
    kept = np.asarray(kept, bool)
    if kept.all():
        return None
    splits = [split(X[:, j], ~kept) for j in range(X.shape[1])]
    j = int(np.argmax([s["agreement"] for s in splits]))
    return {"name": table[j]["key"]} | splits[j]


def label_text(r, unit_of) -> str:
    """A claim's robustness in words: "robust" or "decided by NAME (gives the verdict
    above 0.034 s, 88 % of the models on their side)"."""
    if r["robust"]:
        return "robust"
    s = r["split"]
    if s is None:
        return r["label"]
    if not np.isfinite(s["at"]):
        return (
            f"not robust: {r['same_share']:.0%} of the models give the verdict, and no one "
            "assumption splits them"
        )
    side = "above" if s["above"] else "below"
    unit = unit_of.get(r["decided_by"], "")
    unit = "" if unit in ("-", "") else f" {unit}"
    return (
        f"decided by {r['decided_by']} (the default's verdict {side} {s['at']:.3g}{unit}; "
        f"{s['agreement']:.0%} of the models on that side)"
    )

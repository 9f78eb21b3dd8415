"""How far each verdict survives what the model assumes: ``--models N``'s analysis.

Model 0 is the defaults (the verdict a plain run states); models 1..N are the draws
of ``study/config/models.py``. For every claim, over the drawn models:

* the share of the plausible ones (``plausible``) that give the default model's
  verdict: at least ``ROBUST`` reads "robust"; otherwise "decided by NAME", NAME the
  drawn assumption that best splits the models into those that give the verdict and
  those that do not, with the value at which it flips (a one-split classifier on that
  assumption, the split with the most models on their side; its agreement is stated),
  where that split beats chance: the best of D splits over N models always finds some
  agreement, so the best split of shuffled verdicts is its null (a permutation test of
  the maximum, p < ``SPLIT_P``); else "not robust" with no deciding assumption;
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
    their side; ``at`` NaN where no cut beats the majority's share)."""
    x, same = np.asarray(x, float), np.asarray(same, bool)
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], same[order]
    n = len(xs)
    base = float(max(ys.mean(), 1 - ys.mean())) if n else float("nan")
    best = {"at": float("nan"), "above": True, "agreement": base}
    if n < 2:
        return best
    # A cut before position i (1..n-1): models [0, i) on one side, [i, n) on the other.
    i = np.arange(1, n)
    below_true = np.cumsum(ys)[:-1]  # verdict-givers below each cut
    above_true = ys.sum() - below_true
    up = (i - below_true + above_true) / n  # the verdict holds above the cut
    down = (below_true + (n - i) - above_true) / n  # ... below it
    valid = xs[1:] != xs[:-1]
    both = np.where(valid[:, None], np.stack([up, down], 1), -np.inf).ravel()
    k = int(np.argmax(both))
    if both[k] > base + 1e-12:
        c = k // 2
        best = {"at": float((xs[c + 1] + xs[c]) / 2), "above": k % 2 == 0,
                "agreement": float(both[k])}  # fmt: skip
    return best


PERMUTATIONS = 200  # of the verdicts among the models, for the best split's p-value
SPLIT_P = 0.05  # "decided by" only where the best split beats chance at this level


def best_split(X, same) -> tuple:
    """``(j, split)``: the assumption whose ``split`` separates the verdicts best."""
    splits = [split(X[:, j], same) for j in range(X.shape[1])]
    j = int(np.argmax([s["agreement"] for s in splits]))
    return j, splits[j]


def split_p_value(X, same, agreement, seed, permutations=PERMUTATIONS) -> float:
    """How often the best split over every assumption reaches ``agreement`` when the
    verdicts are shuffled among the models: the best of D splits over N models finds
    some agreement by chance (a permutation test of the maximum, so it accounts for
    the D tries)."""
    rng = np.random.default_rng([seed, 0x5917])
    same = np.asarray(same, bool)
    hits = sum(
        best_split(X, rng.permutation(same))[1]["agreement"] >= agreement - 1e-12
        for _ in range(permutations)
    )
    return (hits + 1) / (permutations + 1)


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
            si = indices(prob, X[finite], effect[finite], design, seed)
        rank = np.argsort(-np.nan_to_num(si["S1"], nan=-np.inf))
        top = [
            {"name": names[j], "S1": float(si["S1"][j]), "S1_conf": float(si["S1_conf"][j]),
             "ST": float(si["ST"][j]), "ST_conf": float(si["ST_conf"][j])}
            for j in rank[:TOP] if np.isfinite(si["S1"][j])
        ]  # fmt: skip
        j_best, best = best_split(X, same)
        p_split = float("nan")
        if np.isfinite(best["at"]) and share < ROBUST:
            p_split = split_p_value(X, same, best["agreement"], seed)
        decider = names[j_best] if p_split < SPLIT_P else None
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
                "split": None if robust else best,
                "split_p": p_split,
                "split_name": names[j_best],
                "effect_default": claim["effect"],
                "effect_low": float(np.nanmin(effect)) if finite.any() else float("nan"),
                "effect_high": float(np.nanmax(effect)) if finite.any() else float("nan"),
                "effect_changes_sign": crosses,
                "top": top,
                "indices_over": int(finite.sum()),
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
        "indices_over": 0, "split_p": nan, "split_name": None,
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
    if not r["decided_by"]:
        chance = (
            f" (the best, {r['split_name']}, p = {r['split_p']:.2f})"
            if np.isfinite(r["split_p"])
            else ""
        )
        return (
            f"not robust: {r['same_share']:.0%} of the models give the verdict, and no one "
            f"assumption splits them beyond chance{chance}"
        )
    side = "above" if s["above"] else "below"
    unit = unit_of.get(r["decided_by"], "")
    unit = "" if unit in ("-", "") else f" {unit}"
    return (
        f"decided by {r['decided_by']} (the default's verdict {side} {s['at']:.3g}{unit}; "
        f"{s['agreement']:.0%} of the models on that side, p = {r['split_p']:.3f} against "
        "shuffled verdicts)"
    )


def of_dataset(ds) -> list:
    """``of_claims`` of a ``models.nc`` (a run's, or one made by an earlier version):
    every claim's robustness from the verdicts, effects and draws it holds."""
    keys = [str(a) for a in ds["assumption"].values]
    coords = [ds[k.split(".")[1]] for k in keys]
    table = [{"key": k, "low": c.attrs["range"][0], "high": c.attrs["range"][1]}
             for k, c in zip(keys, coords)]  # fmt: skip
    X = np.stack([c.values for c in coords], 1)
    per_model = [
        [
            {"claim": str(claim), "kind": str(kind), "verdict": str(v), "effect": float(e)}
            for claim, kind, v, e in zip(
                ds["claim"].values, ds["kind"].values, ds["verdict"].values[m],
                ds["effect"].values[m],
            )
        ]
        for m in range(ds.sizes["model"])
    ]  # fmt: skip
    kept = ds["plausible"].values.astype(bool)[1:]
    return of_claims(
        per_model, table, X[1:], ds.attrs["design"], int(ds.attrs["models_seed"]), kept
    )

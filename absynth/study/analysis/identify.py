"""Identify a joint coordination from joint velocities (seed section III-B).

The seed identifies its constraint from the transparent-mode reaches: linear
regressions between the joint velocities taken two by two, keeping the most
linear pair (it found q2-q4, C = [0 0.75 0 1]); and names PCA on the joint
velocities as the next step. Both work on the joint-velocity covariance, which
a rollout accumulates exactly (``metrics.velocity_covariance``).

``limits`` says what the data can and cannot say: bootstrap resamples of the
pointings give the probability that the top pair stays on top, the interval of
its r2 margin over the runner-up, and the angle within which the PCA direction
(a synergy on all four joints) is known, with the eigengap that decides it.
``null_regression`` regresses the arm's null-space speed on the hand velocity
(a synergy makes the redundant motion a function of the task motion) and gives
the synergy that regression implies. Either method says "not identifiable from
this protocol" where its margin is within the noise, instead of forcing a pair.
"""

import itertools

import numpy as np

from absynth.sim import metrics

PAIRS = tuple(itertools.combinations(range(4), 2))


def pairwise(cov):
    """Regression of qdot_j on qdot_i for every pair i < j.

    Args:
      cov: (4, 4) joint-velocity covariance [rad^2/s^2].

    Returns:
      A list of dicts ``{"pair": (i, j) 1-based, "slope", "r2", "C"}``; ``C`` is the
      constraint row the regression implies, ``qdot_j - slope qdot_i = 0``,
      scaled like the seed's (the second joint's coefficient 1).
    """
    cov = np.asarray(cov, float)
    out = []
    for i, j in PAIRS:
        slope = cov[i, j] / cov[i, i] if cov[i, i] > 0 else 0.0
        denom = cov[i, i] * cov[j, j]
        r2 = cov[i, j] ** 2 / denom if denom > 0 else 0.0
        C = np.zeros(4)
        C[i], C[j] = -slope, 1.0
        out.append(
            {"pair": (i + 1, j + 1), "slope": float(slope), "r2": float(r2), "C": C.tolist()}
        )
    return out


def most_linear_pair(cov):
    """The pairwise regression with the largest r2 (the seed's choice)."""
    return max(pairwise(cov), key=lambda p: p["r2"])


def pca_constraint(cov, rows=1):
    """The ``rows`` directions in which the joint velocity varies least.

    The eigenvectors of the covariance with the smallest eigenvalues: along
    them ``C qdot`` stays near 0, an l-row constraint on all four joints.

    Returns:
      ``(C, explained)``: (rows, 4) unit rows (sign: largest entry positive), and
      the share of the velocity variance each row leaves unexplained.
    """
    cov = np.asarray(cov, float)
    w, v = np.linalg.eigh(cov)
    C = v[:, :rows].T
    C = C * np.sign(C[np.arange(rows), np.abs(C).argmax(axis=1)])[:, None]
    return C, (w[:rows] / w.sum()).tolist()


# Thresholds of "identifiable", fixed before the data.
TOP_PAIR_P = 0.95  # the top pair is top in >= 95 % of bootstrap resamples (a 95 % rule)
# The PCA direction is known within this angle in 95 % of resamples: 10 deg is less than
# the angle between the seed's [0 0.75 0 1] and its feasible neighbours ([0 1 0 2] and
# [0 1 0 3] lie 15 and 20 deg from it); assumed.
PCA_ANGLE_DEG = 10.0
NOT_IDENTIFIABLE = "not identifiable from this protocol"


def _pair_r2(cov):
    """(..., 6) ``pairwise``'s r2 of every pair, in ``PAIRS``' order (0 where a joint does
    not move)."""
    i, j = np.array(PAIRS).T
    cij, cii, cjj = cov[..., i, j], cov[..., i, i], cov[..., j, j]
    denom = cii * cjj
    return np.where(denom > 0, cij**2 / np.where(denom > 0, denom, 1.0), 0.0)


def _angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    cos = abs(np.sum(a * b, -1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def limits(sums, resamples: int = 999, seed: int = 0) -> dict:
    """What the pointings' joint velocities can say of the coupling.

    Args:
      sums: each pointing's ``ReachSums`` (host arrays, leading axis the pointings).
      resamples: bootstrap resamples of the pointings (with replacement).

    Returns:
      A dict: ``pair`` (the top pair's ``most_linear_pair``), ``runner_up``,
      ``r2_margin`` (top minus runner-up) with its 95 % bootstrap interval,
      ``p_top`` (share of resamples whose top pair is the same), ``pair_verdict``;
      ``pca_c`` (the unit smallest-variance direction), ``eigengap`` (second smallest
      over smallest eigenvalue) with its interval, ``pca_angle_95_deg`` and
      ``pca_verdict``. A verdict is the coupling in words, or ``NOT_IDENTIFIABLE``.
    """
    n = int(np.shape(sums.steps)[0])
    cov = metrics.velocity_covariance(metrics.pooled(sums))
    ranked = sorted(pairwise(cov), key=lambda p: -p["r2"])
    top, second = ranked[0], ranked[1]
    c, _ = pca_constraint(cov)
    w = np.linalg.eigvalsh(cov)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))
    # Every resample at once: its pooled sums are the pointings' weighted by how often
    # each was drawn.
    counts = np.zeros((resamples, n))
    np.add.at(counts, (np.arange(resamples)[:, None], idx), 1)
    per = [np.asarray(x, float) for x in (sums.steps, sums.qdot_sum, sums.qdot_outer)]
    drawn = type(sums)(*(np.asarray(x) for x in sums))._replace(
        steps=counts @ per[0],
        qdot_sum=counts @ per[1],
        qdot_outer=np.einsum("rn,nij->rij", counts, per[2]),
    )
    cb = np.asarray(metrics.velocity_covariance(drawn), float).reshape(resamples, 4, 4)
    r2 = _pair_r2(cb)  # (resamples, 6), in PAIRS' order
    order = [tuple(np.add(q, 1)) for q in PAIRS]
    top_k, second_k = order.index(tuple(top["pair"])), order.index(tuple(second["pair"]))
    p_top = int(np.sum(np.argmax(r2, 1) == top_k)) if resamples else 0
    margins = r2[:, top_k] - r2[:, second_k]
    wb, vb = np.linalg.eigh(cb)
    gaps = wb[:, 1] / np.maximum(wb[:, 0], 1e-300)
    angles = _angle_deg(vb[:, :, 0], c[0])
    p_top = p_top / max(resamples, 1)
    angle95 = float(np.quantile(angles, 0.95)) if resamples else None
    pair_ok = resamples > 0 and p_top >= TOP_PAIR_P
    pca_ok = angle95 is not None and angle95 < PCA_ANGLE_DEG
    q = f"q{top['pair'][0]}-q{top['pair'][1]}"
    return {
        "pointings": n,
        "resamples": resamples,
        "pair": top,
        "runner_up": second,
        "r2_margin": float(top["r2"] - second["r2"]),
        "r2_margin_interval": np.quantile(margins, [0.025, 0.975]).tolist() if resamples else None,
        "p_top": float(p_top),
        "pair_verdict": f"{q}, slope {top['slope']:.3g}" if pair_ok else NOT_IDENTIFIABLE,
        "pca_c": c[0].tolist(),
        "eigengap": float(w[1] / max(w[0], 1e-300)),
        "eigengap_interval": np.quantile(gaps, [0.025, 0.975]).tolist() if resamples else None,
        "pca_angle_95_deg": angle95,
        "pca_verdict": (
            f"c = {np.round(c[0], 3).tolist()} within {angle95:.1f} deg"
            if pca_ok
            else NOT_IDENTIFIABLE
        ),
    }


IRLS_ITERATIONS = 50


def _null_fits(v, n, weight):
    """(B, 4) the synergy fitted to ``weight``'s samples, one fit per row: iteratively
    reweighted least squares of the null-space speed, every fit at once. ``v``, ``n``
    (samples, 4) the joint velocities and null directions; ``weight`` (B, samples) how
    often each sample counts in each fit."""
    outer = (v[:, :, None] * v[:, None, :]).reshape(len(v), 16)

    def smallest(w):  # the eigenvector of the weighted scatter's smallest eigenvalue
        return np.linalg.eigh((w @ outer).reshape(-1, 4, 4))[1][..., 0]

    c = smallest(weight)  # start: uncentred PCA
    active = np.arange(len(weight))
    for _ in range(IRLS_ITERATIONS):
        w = weight[active] / np.maximum((c[active] @ n.T) ** 2, 1e-4)
        new = smallest(w)
        new = new * np.sign(np.sum(new * c[active], -1))[:, None]
        done = np.linalg.norm(new - c[active], axis=-1) < 1e-12
        c[active] = new
        active = active[~done]
        if not len(active):
            break
    return c


def null_regression(arm, q, qdot, mask, resamples: int = 999, seed: int = 0) -> dict:
    """The arm's null-space speed regressed on its hand velocity, the synergy the parameter.

    At each sample the joint velocity splits into the part that moves the hand,
    ``u = J+ xdot`` (``J`` the posture's pointer Jacobian, ``xdot = J qdot``), and the
    speed ``s = n . qdot`` along the arm's null direction ``n``. A synergy
    ``c . qdot = 0`` makes the redundant motion a function of the task motion:
    ``s = -(c . u) / (c . n)``. ``c`` is fitted to that model by least squares on
    ``s`` (iteratively reweighted: the residual ``(c . qdot) / (c . n)`` is a
    null-space speed [rad/s]), so it weighs errors by what they do to the redundant
    motion, where PCA weighs every joint alike; without noise both are exact. R2 is
    the share of the null-space speed's second moment the hand velocity explains
    through the synergy (1: a synergy; near 0: redundant motion of its own).

    Args:
      arm: a ``reachability.ArmKinematics``.
      q, qdot: (pointings, samples, 4) the arm's joint angles and velocities.
      mask: (pointings, samples) the samples of the reach.
      resamples: bootstrap resamples of the pointings, for the angle within which the
        fitted synergy is known.

    Returns:
      ``{"c", "r2", "samples", "angle_95_deg"}`` (``c`` unit, largest entry positive).
    """
    q, qdot, mask = np.asarray(q, float), np.asarray(qdot, float), np.asarray(mask, bool)
    P = q.shape[0]
    owner, step = np.nonzero(mask)  # every sample of the reaches, pointing by pointing
    jac = np.stack([arm.kinematics(x)[1] for x in q[owner, step]])
    n = np.linalg.svd(jac)[2][:, -1]  # (samples, 4) each posture's null direction
    n = n * np.sign(n @ n[0])[:, None]  # one orientation along the reaches
    v = qdot[owner, step]
    rng = np.random.default_rng(seed)
    # The fit of every pointing (row 0) and of each bootstrap resample of them at once:
    # how often each pointing is drawn.
    drawn = rng.integers(0, P, (resamples, P))
    counts = np.ones((1 + resamples, P))
    counts[1:] = 0
    np.add.at(counts, (1 + np.arange(resamples)[:, None], drawn), 1)
    c = _null_fits(v, n, counts[:, owner])
    full = c[0]
    resid = (v @ full) / np.where(np.abs(n @ full) > 1e-2, n @ full, 1e-2)
    s = np.sum(v * n, 1)
    r2 = 1.0 - float(resid @ resid) / max(float(s @ s), 1e-300)
    c = c * np.sign(c[np.arange(len(c)), np.abs(c).argmax(1)])[:, None]
    angles = _angle_deg(c[1:], c[:1])
    c, samples = c[0], len(s)
    return {
        "c": c.tolist(),
        "r2": r2,
        "samples": int(samples),
        "angle_95_deg": float(np.quantile(angles, 0.95)) if resamples else None,
    }

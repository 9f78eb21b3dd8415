"""Identify a joint coordination from joint velocities (seed section III-B).

The seed identifies its constraint from the transparent-mode reaches: linear
regressions between the joint velocities taken two by two, keeping the most
linear pair (it found q2-q4, C = [0 0.75 0 1]); and names PCA on the joint
velocities as the next step. Both work on the joint-velocity covariance, which
a rollout accumulates exactly (``metrics.velocity_covariance``).
"""

import itertools

import numpy as np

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


def coupling_of(C, pair=(2, 4)):
    """The slope qdot_j / qdot_i a one-row constraint implies for a joint pair (1-based)."""
    C = np.asarray(C, float).reshape(-1)
    i, j = pair[0] - 1, pair[1] - 1
    return float(-C[i] / C[j]) if C[j] != 0 else float("inf")

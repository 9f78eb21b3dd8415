"""Numerics that stay finite in value and gradient at their singular points.

The "double where": ``jnp.where(c, f(x), g)`` alone still differentiates
``f`` at the masked points, and an infinite partial times a zero cotangent is
NaN. Feeding ``f`` a harmless input where the branch is masked keeps both the
value and the gradient finite.
"""

import jax
import jax.numpy as jnp
import numpy as np


def safe_div(num, den, fill=0.0):
    """``num / den`` where ``den != 0``, ``fill`` elsewhere; finite gradients everywhere."""
    nonzero = den != 0
    safe_den = jnp.where(nonzero, den, 1.0)
    return jnp.where(nonzero, num / safe_den, fill)


def safe_sqrt(x):
    """``sqrt(x)`` with a zero (not infinite) gradient at ``x = 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm with a zero (not NaN) gradient at ``x = 0``."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def straight_through(x, x_processed):
    """``x_processed`` in value, identity in gradient (for quantisers)."""
    return x + jax.lax.stop_gradient(x_processed - x)


def det3(a, b, c):
    """Determinant of the 3x3 matrix with columns a, b, c (triple product)."""
    return jnp.dot(a, jnp.cross(b, c))


def spd_solve(A, b):
    """Solve ``A x = b`` for a small symmetric positive definite ``A`` (n static).

    An unrolled Cholesky factorisation in plain array ops: on a GPU this fuses
    with its neighbours instead of calling a batched LAPACK kernel per step.
    """
    n = len(b)  # A: anything indexed as A[i, j]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def materialise(tree):
    """``tree`` unchanged in value, computed once into memory, read by every consumer.

    XLA fuses a cheap producer into each of its consumers and evaluates it per
    output element, so a chain of scalar arithmetic read by many outputs (the
    joint-space inertia's entries from one set of frames) is recomputed in each;
    ``lax.optimization_barrier`` does not stop that, since XLA removes barriers
    before fusing. A reduction ends a fusion: the leaves, stacked, are summed with
    a zero XLA cannot fold, ``-min(|x|, 0)``, so they are written once. That zero is
    -0 for every number, infinities included (``0 * x`` would make them NaN), so the
    values are those of ``tree``, signed zeros and infinities too.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    traced = [i for i, x in enumerate(leaves) if not isinstance(x, float)]  # floats: constants
    out = list(leaves)
    flat = jnp.concatenate([jnp.ravel(leaves[i]) for i in traced])
    flat = jnp.stack([flat, -jnp.minimum(jnp.abs(flat), 0.0)]).sum(axis=0)
    start = 0
    for i in traced:
        size = int(np.prod(np.shape(leaves[i])))
        out[i] = flat[start : start + size].reshape(np.shape(leaves[i]))
        start += size
    return jax.tree_util.tree_unflatten(treedef, out)

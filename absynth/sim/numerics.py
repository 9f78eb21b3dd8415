"""Numerics of the control step: finite at singular points, and small algebra that fuses.

The "double where": ``jnp.where(c, f(x), g)`` alone still differentiates
``f`` at the masked points, and an infinite partial times a zero cotangent is
NaN. Feeding ``f`` a harmless input where the branch is masked keeps both the
value and the gradient finite.

Small fixed-size algebra (``vdot``, ``sumsq``, ``matvec``, ``rmatvec``, ``matmul``,
``take``, ``amax``, ``all_true``): the step's vectors have 3 or 4 entries, and on a
GPU each ``dot_general``, reduction or gather of them ends a kernel (a reduction is
the root of its fusion, a product with a matrix shared by the batch becomes a GEMM
call). Where the code is traced for a GPU (``written_out``) they are sums of
products over their static size, which fuse with their neighbours; the values are
the same up to the order of float additions. On a CPU each is the array operation
it names.
"""

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

from absynth import jaxenv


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
    if written_out() and axis in (-1, jnp.ndim(x) - 1):
        sq = vdot(x, x)
        return safe_sqrt(sq[..., None] if keepdims else sq)
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def straight_through(x, x_processed):
    """``x_processed`` in value, identity in gradient (for quantisers)."""
    return x + jax.lax.stop_gradient(x_processed - x)


def det3(a, b, c):
    """Determinant of the 3x3 matrix with columns a, b, c (triple product)."""
    if not written_out():
        return jnp.dot(a, jnp.cross(b, c))
    return (
        a[0] * (b[1] * c[2] - b[2] * c[1])
        + a[1] * (b[2] * c[0] - b[0] * c[2])
        + a[2] * (b[0] * c[1] - b[1] * c[0])
    )


# --- small fixed-size algebra (see the module docstring) ------------------------------


def written_out() -> bool:
    """Whether the small algebra is written out as sums of products: where the code is
    traced for a GPU (``jaxenv.compute_platform``).

    On a CPU each helper is the array operation it stands for (``jnp.dot``, ``@``,
    ``jnp.sum``, a gather): XLA's CPU compiler runs a dot the same way at any batch
    size, while the written-out sums round differently with the batch (its vector
    loops and their remainders), and a sweep's numbers must be the same bits whatever
    its split over devices (tests/study/test_sweep.py). A GPU runs each lane's
    arithmetic in a thread, and there a dot or reduction of 3 or 4 entries is a kernel
    of its own: 61 kernels a step at 1,024 lanes on an H100 (benchmarks/NOTES.md, v7).
    """
    return jaxenv.compute_platform() != "cpu"


def _sum(terms):
    return functools.reduce(operator.add, terms)


def vdot(a, b):
    """``a . b`` over the last axis (static size): ``(..., n), (..., n) -> (...)``."""
    if not written_out():
        return jnp.dot(a, b)
    return _sum(a[..., i] * b[..., i] for i in range(jnp.shape(a)[-1]))


def sumsq(x):
    """``sum(x**2)`` over the last axis (static size)."""
    if not written_out():
        return jnp.sum(x**2, axis=-1)
    return vdot(x, x)


def matvec(A, x):
    """``A x``: ``(m, n), (n,) -> (m,)``."""
    if not written_out():
        return A @ x
    return _sum(A[..., :, k] * x[..., None, k] for k in range(jnp.shape(A)[-1]))


def rmatvec(A, x):
    """``A^T x``: ``(m, n), (m,) -> (n,)``."""
    if not written_out():
        return A.T @ x
    return _sum(A[..., k, :] * x[..., k, None] for k in range(jnp.shape(A)[-2]))


def matmul(A, B):
    """``A B``: ``(m, n), (n, p) -> (m, p)``."""
    if not written_out():
        return A @ B
    return _sum(A[..., :, k, None] * B[..., None, k, :] for k in range(jnp.shape(A)[-1]))


def take(x, index, axis=0):
    """``x`` at static (1-D) indices along axis 0 or 1: a slice where they are a
    contiguous run, else one entry at a time."""
    index = np.asarray(index)
    lead = (slice(None),) * axis
    if not written_out():
        return x[lead + (index,)]
    if len(index) and np.all(np.diff(index) == 1):
        return x[lead + (slice(int(index[0]), int(index[-1]) + 1),)]
    return jnp.stack([x[lead + (int(i),)] for i in index], axis=axis)


def amax(x):
    """The largest entry of a small array (static size)."""
    if not written_out():
        return jnp.max(x)
    flat = jnp.ravel(x)
    return functools.reduce(jnp.maximum, [flat[i] for i in range(flat.size)])


def all_true(x):
    """Whether every entry of a small boolean array is true (static size)."""
    if not written_out():
        return jnp.all(x)
    flat = jnp.ravel(x)
    return functools.reduce(operator.and_, [flat[i] for i in range(flat.size)])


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
    a zero XLA cannot fold (``0 * x`` is NaN for an infinite ``x``), so they are
    written once. The values are those of ``tree`` for every finite leaf.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    traced = [i for i, x in enumerate(leaves) if not isinstance(x, float)]  # floats: constants
    out = list(leaves)
    flat = jnp.concatenate([jnp.ravel(leaves[i]) for i in traced])
    flat = jnp.stack([flat, 0.0 * flat]).sum(axis=0)
    start = 0
    for i in traced:
        size = int(np.prod(np.shape(leaves[i])))
        out[i] = flat[start : start + size].reshape(np.shape(leaves[i]))
        start += size
    return jax.tree_util.tree_unflatten(treedef, out)

"""Small vectors and rotations written out as scalars, for ``sim.chain``.

A 3-vector is a tuple of three scalars and a rotation a tuple of three rows:
every operation is then elementwise on (batch,) arrays, with no reduction, no
stacking or slicing of tiny axes (which a batch turns into transposes). A scalar
is a JAX array or, for the model's constant geometry (hinge axes, frame
rotations), a Python float: products with a constant 0 or 1 are dropped while
tracing, so a program holds only a tree's non-zero terms.
"""

import mujoco
import numpy as np


def is_constant(x, value):
    return isinstance(x, float) and x == value


def times(a, b):
    if is_constant(a, 0.0) or is_constant(b, 0.0):
        return 0.0
    if is_constant(a, 1.0):
        return b
    if is_constant(b, 1.0):
        return a
    if is_constant(a, -1.0):
        return -b
    if is_constant(b, -1.0):
        return -a
    return a * b


def plus(a, b):
    if is_constant(a, 0.0):
        return b
    if is_constant(b, 0.0):
        return a
    return a + b


def minus(a, b):
    if is_constant(b, 0.0):
        return a
    if is_constant(a, 0.0):
        return -b
    return a - b


def vec(x):
    return (x[0], x[1], x[2])


def add(a, b):
    return tuple(plus(x, y) for x, y in zip(a, b))


def sub(a, b):
    return tuple(minus(x, y) for x, y in zip(a, b))


def scale(a, s):
    return tuple(times(x, s) for x in a)


def dot(a, b):
    return plus(plus(times(a[0], b[0]), times(a[1], b[1])), times(a[2], b[2]))


def cross(a, b):
    return (
        minus(times(a[1], b[2]), times(a[2], b[1])),
        minus(times(a[2], b[0]), times(a[0], b[2])),
        minus(times(a[0], b[1]), times(a[1], b[0])),
    )


def vsum(vectors):
    out = (0.0, 0.0, 0.0)
    for v in vectors:
        out = add(out, v)
    return out


def mul_diag(a, d):
    return tuple(times(x, y) for x, y in zip(a, d))


def apply(R, v):
    return (dot(R[0], v), dot(R[1], v), dot(R[2], v))


def transpose(R):
    return tuple(zip(*R))


def mul(A, B):
    Bt = transpose(B)
    return tuple(tuple(dot(row, col) for col in Bt) for row in A)


def constant_rotation(quat):
    """A unit quaternion's rotation as Python floats (exact 0 and 1 where they are)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, float) / np.linalg.norm(quat))
    R[np.abs(R) < 1e-15] = 0.0
    return tuple(tuple(float(e) for e in row) for row in R.reshape(3, 3))


def constant_vector(x):
    return tuple(float(e) for e in x)


def rotation(axis, c, s):
    """Rodrigues: the rotation about the unit ``axis`` by the angle of cosine ``c``, sine ``s``."""
    x, y, z = axis
    t = 1.0 - c
    return (
        (
            plus(c, times(t, x * x)),
            minus(times(t, x * y), times(s, z)),
            plus(times(t, x * z), times(s, y)),
        ),
        (
            plus(times(t, x * y), times(s, z)),
            plus(c, times(t, y * y)),
            minus(times(t, y * z), times(s, x)),
        ),
        (
            minus(times(t, x * z), times(s, y)),
            plus(times(t, y * z), times(s, x)),
            plus(c, times(t, z * z)),
        ),
    )

"""Numerics that stay finite in value and gradient at their singular points.

The "double where": ``jnp.where(c, f(x), g)`` alone still differentiates
``f`` at the masked points, and an infinite partial times a zero cotangent is
NaN. Feeding ``f`` a harmless input where the branch is masked keeps both the
value and the gradient finite.
"""

import jax
import jax.numpy as jnp


def safe_div(num, den, fill=0.0):
    """``num / den`` where ``den != 0``, ``fill`` elsewhere; finite gradients everywhere."""
    nonzero = den != 0
    safe_den = jnp.where(nonzero, den, 1.0)
    return jnp.where(nonzero, num / safe_den, fill)


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm with a zero (not NaN) gradient at ``x = 0``."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def straight_through(x, x_processed):
    """``x_processed`` in value, identity in gradient (for quantisers)."""
    return x + jax.lax.stop_gradient(x_processed - x)


def soft_limit_torque(q, lower, upper, stiffness, width):
    """Smooth penalty torque that pushes ``q`` back inside ``[lower, upper]``.

    Zero well inside the range, ``stiffness * overshoot`` well outside it, and
    smooth across the bounds over a band of ``width`` [rad]; it adds no
    constraint rows to the MuJoCo model.
    """
    push_up = jax.nn.softplus((lower - q) / width)
    push_down = jax.nn.softplus((q - upper) / width)
    return stiffness * width * (push_up - push_down)

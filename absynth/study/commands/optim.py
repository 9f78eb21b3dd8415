"""Adam with projection onto box bounds, as ``(init, update)`` pure functions over pytrees.

Kingma & Ba (2015), with bias correction; after each step the parameters are
clipped into their bounds (projected gradient). No optax: the few lines are the
whole optimiser, and every state is a pytree a test can compare.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class AdamState(NamedTuple):
    count: jax.Array  # steps taken
    mu: object  # first-moment estimate, same tree as the parameters
    nu: object  # second-moment estimate


def adam_init(params) -> AdamState:
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(count=jnp.zeros((), jnp.int32), mu=zeros, nu=zeros)


def adam_update(grads, state: AdamState, params, lr, lower, upper, b1=0.9, b2=0.999, eps=1e-8):
    """One projected Adam step.

    Args:
      grads: gradient of the loss, same tree as ``params``.
      state: the optimiser state.
      params: current parameters.
      lr: step size for this step.
      lower, upper: bounds, same tree as ``params`` (use +-inf for none).

    Returns:
      ``(new_params, new_state)``; every new parameter lies in its bounds.
    """
    count = state.count + 1
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, state.nu, grads)
    c1 = 1 - b1 ** count.astype(jnp.float32)
    c2 = 1 - b2 ** count.astype(jnp.float32)

    def step(p, m, v, lo, hi):
        return jnp.clip(p - lr * (m / c1) / (jnp.sqrt(v / c2) + eps), lo, hi)

    new = jax.tree_util.tree_map(step, params, mu, nu, lower, upper)
    return new, AdamState(count=count, mu=mu, nu=nu)


def schedule(kind: str, base: float, steps: int, decay: float = 0.1):
    """Step size of step ``i`` (0-based): constant, cosine to ``decay * base``, or exponential."""
    import math

    if kind == "constant":
        return lambda i: base
    if kind == "cosine":
        return lambda i: base * (decay + (1 - decay) * 0.5 * (1 + math.cos(math.pi * i / steps)))
    if kind == "exponential":
        return lambda i: base * decay ** (i / max(steps, 1))
    raise ValueError(f"unknown schedule {kind!r}: constant, cosine or exponential")

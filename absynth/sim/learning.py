"""What the subject learns from one trial to the next: a two-rate state-space learner.

Smith, Ghazizadeh & Shadmehr 2006 (PLoS Biol 4:e179). Per trial n, with e(n)
the error the subject felt on trial n:

    x_f(n+1) = A_f x_f(n) + B_f e(n)      fast: learns quickly, forgets quickly
    x_s(n+1) = A_s x_s(n) + B_s e(n)      slow: learns slowly, retains
    x(n)     = x_f(n) + x_s(n)

What is learnt. ``x`` [N m] is the subject's expectation of the interaction
torque it will feel along its arm's redundant direction ``n`` during a reach,
as a profile shaped like the planned hand speed (``speed_profile``): the field
is viscous, so what it asks along ``n`` grows and fades with the movement's
speed, and velocity-tuned primitives are how force-field learning is modelled
(Thoroughman & Shadmehr 2000). The subject's feedforward adds ``-x phi(t) n``
(``subject.muscle_torque``), so a learnt expectation is a learnt compensation.
The hand's directions are not learnt here: the hand impedance holds the plan
there, and the field acts on the coordination through ``n``.

The error signal. A person cannot sense the field's torque: it acts on the exo,
which the arm feels only through the cuffs (skin and muscle receptors sense
the interaction force; Golgi tendon organs their own muscles' tension). What
the subject can compute is the interaction it felt beyond what its internal
model predicted (the exo's inertia and residual dynamics it has learnt, scaled
by ``exo_adaptation``): its component along ``n``, projected onto ``phi`` over
the reach, is the felt amplitude ``f_hat``, and the error is the sensory
prediction error ``e = f_hat - x`` (Shadmehr, Smith & Krakauer 2010). For a
perturbation that does not depend on the movement (a probe, below) ``f_hat``
is the perturbation exactly, and ``x(n)`` follows the two-rate model's closed
form; a viscous field's ``f_hat`` changes as the subject learns, which is the
point of simulating it.

Learning rates of 0 switch learning off: every trial then starts from the state
it was given, and a protocol's trials are independent reaches.
"""

from typing import NamedTuple

import jax.numpy as jnp


class LearnerState(NamedTuple):
    """The two learnt states [N m] (any shape: one per lane)."""

    fast: object
    slow: object

    @property
    def total(self):
        return self.fast + self.slow


def naive(shape=(), dtype=jnp.float32) -> LearnerState:
    """A subject who has learnt nothing yet."""
    return LearnerState(fast=jnp.zeros(shape, dtype), slow=jnp.zeros(shape, dtype))


def update(state: LearnerState, error, subject) -> LearnerState:
    """One trial of the two-rate learner (Smith et al. 2006, eqs. above)."""
    return LearnerState(
        fast=subject.retention_fast * state.fast + subject.learning_rate_fast * error,
        slow=subject.retention_slow * state.slow + subject.learning_rate_slow * error,
    )


def felt_amplitude(sums):
    """``f_hat`` [N m]: the unexpected interaction along ``n``, projected onto ``phi``."""
    return sums.felt / jnp.maximum(sums.felt_basis, 1e-9)


def speed_profile(plan, t):
    """``phi(t)``: the planned hand speed, normalised to 1 at its peak (min-jerk) [-]."""
    s = jnp.clip(t / plan.duration, 0.0, 1.0)
    return jnp.where((t > 0) & (t < plan.duration), 16.0 * s**2 * (1.0 - s) ** 2, 0.0)


def asymptote(f, subject):
    """The learnt state a constant perturbation ``f`` converges to [N m].

    The fixed point of the recursion with ``e = f - x``: ``x* = f g / (1 + g)``,
    ``g = B_f / (1 - A_f) + B_s / (1 - A_s)`` (short of ``f`` while A < 1).
    """
    g = subject.learning_rate_fast / (1.0 - subject.retention_fast) + subject.learning_rate_slow / (
        1.0 - subject.retention_slow
    )
    return f * g / (1.0 + g)

"""The constraint-field controller of the seed paper (section II), as pure JAX.

A viscous field that resists only the part of the joint velocity that violates a
chosen coordination ``F(qdot) = 0`` (linear: ``C qdot = 0``) and, with the share
``eps``, feeds energy back along the part that satisfies it. It imposes no
trajectory: at rest, or when the subject already moves along the coordination,
the torque is zero.

Sign erratum. The seed's eqs. (14) and (18)-(19), as printed, do not satisfy its
own power condition (13) together with (15)/(20). The consistent law, used here:

    v     = J^+ F(qdot)          (linear: v = P qdot, P = C^+ C)
    a     = qdot . v             (linear: |P qdot|^2 >= 0)
    b     = |qdot|^2 - a         (linear: |(I - P) qdot|^2 >= 0)
    alpha = a / b
    tau_c = -k [v - eps * alpha * (qdot - v)]

whose mechanical power is exactly ``tau_c . qdot = -(1 - eps) k a``: purely
dissipative at ``eps = 0``, power-neutral at ``eps = 1`` (eq. 13).

Regularisation. ``alpha`` grows without bound as ``qdot`` approaches the row space
of C (``b -> 0``: all of the motion violates the constraint), and the seed warns
that large alpha is a large positive feedback. absynth caps it explicitly:
``alpha = min(a / b, alpha_max)``. Where ``a < alpha_max * b`` the law (and the
power identity) is exact; where the cap is active the field dissipates more,
``power = -k (a - eps * alpha_max * b)``. At ``qdot = 0`` and at ``b = 0`` the
values and the gradients are finite (double-where division).

The general viscous field the seed argues against (its eq. 4, ARMin's joint
impedance), ``tau_v = -K qdot`` with any 4 x 4 viscosity K, is the second law here
(``viscous_field_torque``; ``K = k P`` is the constraint field at ``eps = 0``). A
rollout applies ``tau_c + tau_v``: the constraint law's K is zero, the viscous
law's k is (``LAWS``).

Units: qdot [rad/s], k and K [N m s/rad], torque [N m], power [W].
"""

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim import subject as subj
from absynth.sim.params import Info, check_table

# Default cap on alpha. The identity is exact while the velocity is within
# atan(sqrt(10)) = 72.5 deg of the constraint-satisfying subspace.
ALPHA_MAX = 10.0


class FieldParams(NamedTuple):
    """Controller parameters of one rollout (every leaf may carry a batch axis).

    Attributes:
      k: viscous gain [N m s/rad], >= 0; 0 is the transparent mode.
      eps: non-dissipative share [-] in [0, 1].
      C: (l, n) constraint matrix of full row rank, 1 <= l < n.
      alpha_max: cap on the modulation alpha [-], > 0.
      K: (4, 4) viscosity of the general viscous field [N m s/rad] (any matrix; zero
        for the constraint law).
      kp, kd: the elastic field's stiffness [N m/rad] and damping [N m s/rad] toward
        its reference posture and velocity (``absynth.sim.elastic``; zero otherwise).
    """

    k: jax.Array
    eps: jax.Array
    C: jax.Array
    alpha_max: jax.Array
    K: jax.Array
    kp: jax.Array
    kd: jax.Array


FIELD_INFO = {
    "k": Info("N m s/rad", 0.0, 1e3, "field gain (0: transparent)"),
    "eps": Info("-", 0.0, 1.0, "non-dissipative share"),
    "C": Info("-", help="constraint C qdot = 0, joints q1..q4 in the seed's order", shape="matrix"),
    "alpha_max": Info("-", 0.0, 1e6, "cap on the modulation alpha", open_low=True),
    "K": Info(
        "N m s/rad", -1e3, 1e3, "viscosity matrix of the general viscous field (law = viscous)",
        shape="square",
    ),
    "kp": Info("N m/rad", 0.0, 1e4, "elastic law's stiffness toward its reference posture"),
    "kd": Info("N m s/rad", 0.0, 1e3, "elastic law's damping toward its reference velocity"),
}
check_table(FIELD_INFO, FieldParams._fields, "FieldParams")

# The controller's defaults, the one place they are set: transparent (k = 0), the
# seed's identified natural coupling C = [0 0.75 0 1], alpha capped at ALPHA_MAX.
FIELD_DEFAULTS = FieldParams(
    k=0.0,
    eps=0.0,
    C=subj.PAPER_NATURAL_SYNERGY[None].tolist(),
    alpha_max=ALPHA_MAX,
    K=np.zeros((4, 4)).tolist(),
    kp=0.0,
    kd=0.0,
)

# The field laws a configuration chooses between (``controller.law``).
LAWS = {
    "constraint": "the seed's constraint field -k [P qdot - eps alpha (I - P) qdot] (k, eps, C)",
    "viscous": "the general viscous field -K qdot (controller.K, or controller.K_form scaled "
    "by k)",
    "elastic": "the elastic field -kp (q - q_ref(t)) - kd (qdot - qdot_ref(t)) toward a reach "
    "fixed in advance that holds C (controller.kp, controller.kd)",
}


def field(k=None, eps=None, C=None, alpha_max=None, K=None, kp=None, kd=None) -> FieldParams:
    """The one constructor of the controller's parameters.

    What is not given is ``FIELD_DEFAULTS``'s; host values (numbers, lists, numpy
    arrays) become float64 numpy arrays, JAX arrays and tracers are kept as they
    are (so a gradient flows through). Any leaf may carry a batch axis.
    """

    def leaf(value, default):
        value = default if value is None else value
        return value if isinstance(value, jax.Array) else np.asarray(value, float)

    return FieldParams(*map(leaf, (k, eps, C, alpha_max, K, kp, kd), FIELD_DEFAULTS))


# The gains whose zero turns each law off (the transparent mode), every law's and each's.
GAINS = ("k", "K", "kp", "kd")
LAW_GAINS = {"constraint": ("k",), "viscous": ("k", "K"), "elastic": ("k", "kp", "kd")}


def off(params: FieldParams, where=True, xp=jnp) -> FieldParams:
    """``params`` with every law's gains zero (``GAINS``) where ``where`` holds (a bool, or
    one per row of batched gains), shapes and batch axes kept."""
    where = xp.asarray(where)

    def zero(g):
        g = xp.asarray(g)
        w = where.reshape(where.shape + (1,) * (g.ndim - where.ndim)) if where.ndim else where
        return xp.where(w, xp.zeros_like(g), g)

    return params._replace(**{g: zero(getattr(params, g)) for g in GAINS})


def transparent(C=None) -> FieldParams:
    """The field off: k = 0 (and eps = 0) along ``C`` (default the natural coupling;
    at k = 0 the C acts on nothing)."""
    return field(k=0.0, eps=0.0, C=C)


def projector(C: jax.Array) -> jax.Array:
    """Orthogonal projector onto the row space of C: ``P = C^T (C C^T)^-1 C``.

    Args:
      C: (l, n) constraint matrix of full row rank.

    Returns:
      (n, n) symmetric projector; ``P qdot`` is the part of ``qdot`` that violates
      ``C qdot = 0``. Computed once per rollout, not per control step.
    """
    _check_constraint_shape(C)
    xp = np if isinstance(C, np.ndarray) else jnp  # numpy in, float64 numpy out (host use)
    return C.T @ xp.linalg.solve(C @ C.T, C)


def field_alpha(a, b, alpha_max):
    """The modulation ``alpha = a / b``, capped at ``alpha_max``.

    Returns ``alpha_max`` where ``a >= alpha_max * b`` (which covers ``b = 0``);
    there the value is irrelevant when ``qdot`` lies in the constraint's row space,
    since it multiplies ``qdot - v = 0``.
    """
    exact = a < alpha_max * b  # implies b > 0, for any sign of a
    return jnp.where(exact, a / jnp.where(exact, b, 1.0), alpha_max)


def _field_from_violation(qdot, violation, k, eps, alpha_max):
    a = jnp.dot(qdot, violation)
    b = jnp.dot(qdot, qdot) - a
    alpha = field_alpha(a, b, alpha_max)
    torque = -k * (violation - eps * alpha * (qdot - violation))
    capped = (b > 0) & (a > alpha_max * b)  # the cap changed the torque
    return torque, capped


def projected_field_torque(qdot, P, k, eps, alpha_max=ALPHA_MAX):
    """Linear law (seed eqs. 16-20, erratum resolved) from a precomputed projector.

    This is the per-step form used inside rollouts.

    Args:
      qdot: (n,) joint velocity [rad/s].
      P: (n, n) projector from ``projector(C)``.
      k: gain [N m s/rad].
      eps: non-dissipative share [-].
      alpha_max: cap on alpha.

    Returns:
      ``(torque, capped)``: (n,) joint torque [N m] and whether the cap changed it
      (``a > alpha_max * b`` with ``b > 0``; at ``b = 0`` the capped term vanishes).
    """
    return _field_from_violation(qdot, P @ qdot, k, eps, alpha_max)


def field_torque(qdot, C, k, eps, alpha_max=ALPHA_MAX):
    """Linear constraint-field torque ``tau_c`` for ``C qdot = 0``.

    Args:
      qdot: (n,) joint velocity [rad/s].
      C: (l, n) constraint matrix, full row rank, 1 <= l < n.
      k: gain [N m s/rad].
      eps: non-dissipative share [-] in [0, 1].
      alpha_max: cap on alpha (see module docstring).

    Returns:
      (n,) joint torque [N m]. Its power ``tau . qdot`` is exactly
      ``-(1 - eps) * k * qdot^T P qdot`` wherever the cap is inactive.
    """
    _check_velocity_shape(qdot, C.shape[-1])
    torque, _ = projected_field_torque(qdot, projector(C), k, eps, alpha_max)
    return torque


def nonlinear_field_torque(F: Callable[[jax.Array], jax.Array], qdot, k, eps, alpha_max=ALPHA_MAX):
    """General constraint-field torque for ``F(qdot) = 0`` (seed eqs. 5-15).

    ``J = dF/dqdot`` by forward-mode autodiff; ``J^+ F = J^T (J J^T)^-1 F`` by an
    l x l solve (no SVD). For a linear ``F(qdot) = C qdot`` this equals
    ``field_torque(qdot, C, k, eps)``.

    Args:
      F: constraint function from (n,) joint velocity to (l,) residuals; its
        Jacobian must have full row rank at ``qdot``.
      qdot: (n,) joint velocity [rad/s].
      k: gain [N m s/rad].
      eps: non-dissipative share [-].
      alpha_max: cap on alpha.

    Returns:
      (n,) joint torque [N m]; power ``-(1 - eps) k qdot . J^+ F`` (uncapped).
    """
    residual = F(qdot)
    J = jax.jacfwd(F)(qdot)
    violation = J.T @ jnp.linalg.solve(J @ J.T, residual)
    torque, _ = _field_from_violation(qdot, violation, k, eps, alpha_max)
    return torque


def viscous_field_torque(qdot, K):
    """The general viscous field ``tau_v = -K qdot`` [N m] (seed eq. 4). Its power is
    ``-qdot^T K qdot``, which only K's symmetric part sets: an antisymmetric K (a curl
    between joints) does no work at all."""
    return -(K @ qdot)


def _unit(i, xp):
    return xp.asarray(np.eye(4)[i])


def viscous_form(form: str, C=None, xp=jnp):
    """The viscosity a named form gives per unit gain (``controller.K_form``), (4, 4):

    * ``"constraint"``: ``P_C``, the constraint field at ``eps = 0`` as a viscous one;
    * ``"diagonal"``: ``I``, joint damping on every joint;
    * ``"curl qI-qJ"``: ``e_I e_J^T - e_J e_I^T``, a curl between joints I and J (the
      inter-joint viscous fields of Proietti et al. 2017 are of this kind).
    """
    if form == "constraint":  # any leading (batch) axes of C kept
        C = xp.asarray(C)
        Ct = xp.swapaxes(C, -1, -2)
        return Ct @ xp.linalg.solve(C @ Ct, C)
    if form == "diagonal":
        return xp.eye(4)
    i, j = parse_curl(form)
    return xp.outer(_unit(i, xp), _unit(j, xp)) - xp.outer(_unit(j, xp), _unit(i, xp))


def of_law(params: FieldParams, form: str | None, xp=jnp) -> FieldParams:
    """The parameters a rollout applies for a viscous law given as a named form: ``K =
    k * viscous_form(form, C)`` and ``k = 0`` (any batch axes of k and C kept). Without
    a form (the constraint law, or a viscous K given as a matrix) ``params`` as they are."""
    if form is None:
        return params
    k = xp.asarray(params.k)
    K = k[..., None, None] * viscous_form(form, params.C, xp)
    return params._replace(k=xp.zeros_like(k), K=K)


def parse_curl(form: str) -> tuple:
    """``(I, J)``, 0-based, of a form ``"curl qI-qJ"``; ValueError naming what is allowed."""
    allowed = '"constraint", "diagonal" or "curl qI-qJ" (two different joints of 1-4)'
    parts = form.removeprefix("curl ").split("-") if form.startswith("curl ") else []
    try:
        i, j = (int(p.strip().removeprefix("q")) - 1 for p in parts)
    except ValueError:
        raise ValueError(f"{form!r}: {allowed}") from None
    if len(parts) != 2 or i == j or not (0 <= i < 4 and 0 <= j < 4):
        raise ValueError(f"{form!r}: {allowed}")
    return i, j


def field_power(torque, qdot):
    """Mechanical power of the controller on the joints, ``tau . qdot`` [W]."""
    return jnp.dot(torque, qdot)


def _check_constraint_shape(C):
    if C.ndim != 2 or not 1 <= C.shape[0] < C.shape[1]:
        raise ValueError(f"C must be an (l, n) matrix with 1 <= l < n, got shape {tuple(C.shape)}")


def _check_velocity_shape(qdot, n):
    if qdot.shape != (n,):
        raise ValueError(f"qdot must have shape ({n},) to match C, got {tuple(qdot.shape)}")

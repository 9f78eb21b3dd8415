"""The coupled plant's dynamics, step by step: the kinematics and dynamics of ABLE and
the arm (closed form for their hinge chains, ``absynth.sim.chain``, or MJX's general
stages), one explicit step, Jacobians, ABLE's gravity, the joint stops, dry friction
and the cuffs' spring-dampers. Pure JAX on a ``plant.Model`` (the subject's fields)
and an evaluated ``chain.State``; the model itself is built by ``plant``."""

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim import chain
from absynth.sim.plant import EXO_PREFIX, Model, Plant

# The two ways to evaluate the plant (``SimConfig.dynamics``); they agree to float64
# rounding (tests/sim/test_chain.py).
DYNAMICS = {
    "chain": "closed form for the plant's fixed hinge chains (absynth.sim.chain): few, "
    "fused kernels; the default",
    "mjx": "MJX's general smooth stages (kinematics, com, crb, factor_m, com_vel, rne) "
    "and its solve_m: any model MuJoCo can step without constraints",
}


def _mjx_shapes():
    """MJX's own code broadcasts across ranks; absynth's (and its tests) need not allow it."""
    return jax.numpy_rank_promotion("allow")


def _mjx_stages():
    """MJX's stage modules, imported on first use (``Plant.mjx`` says why)."""
    from mujoco.mjx._src import forward, smooth, support

    return forward, smooth, support


def prepare(plant: Plant, m: Model, dynamics: str = "chain"):
    """What ``evaluate`` reads of ``m`` besides its fields, made once a rollout outside
    its loop: the chain's ``link_fields`` (None for MJX)."""
    return chain.link_fields(m, plant.topology) if dynamics == "chain" else None


def evaluate(
    plant: Plant, m: Model, qpos, qvel, dynamics: str = "chain", lanes=None, links=None
) -> chain.State:
    """Kinematics, joint-space inertia, bias and passive forces at ``(qpos, qvel)``.

    ``m`` is the subject's model (``plant.subject_model``). With ``"mjx"`` the
    state also keeps MJX's ``Data`` (``State.data``), which ``advance`` factorises.
    ``lanes``: ``SimConfig.lanes`` (speed only). ``links``: ``prepare``'s (made here if None).
    """
    if dynamics == "chain":
        return chain.evaluate(m, plant.topology, qpos, qvel, lanes, links)
    if dynamics != "mjx":
        raise ValueError(f"dynamics {dynamics!r}: allowed are {', '.join(DYNAMICS)}")
    mjx_forward, _, mjx_support = _mjx_stages()
    mm = plant.mjx_model(m)
    with _mjx_shapes():
        d = mjx_forward.fwd_position(mm, plant.mjx[1].replace(qpos=qpos, qvel=qvel))
        d = mjx_forward.fwd_velocity(mm, d)
        M = mjx_support.full_m(mm, d)
    return chain.State(
        qpos=d.qpos,
        qvel=d.qvel,
        xpos=d.xpos,
        xipos=d.xipos,
        xaxis=d.xaxis,
        xanchor=d.xanchor,
        site_xpos=d.site_xpos,
        site_xmat=d.site_xmat,
        qM=M,
        qfrc_bias=d.qfrc_bias,
        qfrc_passive=d.qfrc_passive,
        data=d,
    )


def advance(plant: Plant, m: Model, s: chain.State, qfrc_applied, lanes=None, h=None):
    """One semi-implicit Euler step of ``h`` [s] (default: the control period ``plant.dt``)
    from an evaluated state: ``(qpos, qvel)`` next.

    Equivalent to ``mujoco.mj_step`` with ``qfrc_applied`` set, for a model with no
    actuators and no constraint rows (which ``build_plant`` checks), without
    repeating the position and velocity stages the controller already used. The
    MJX path skips MJX's ``fwd_acceleration``: that also projects ``xfrc_applied``
    (body wrenches, always zero here) through every body's Jacobian, work XLA
    cannot drop because it does not know the zeros (benchmarks/NOTES.md, v5).
    """
    if s.data is None:
        qacc = chain.acceleration(plant.topology, s, qfrc_applied, lanes)
        return chain.euler(s, qacc, plant.dt if h is None else h)
    mjx_forward, mjx_smooth, _ = _mjx_stages()
    mm = plant.mjx_model(m)
    if h is not None and h != plant.dt:
        mm = mm.replace(opt=mm.opt.replace(timestep=h))
    d = s.data
    qfrc_smooth = d.qfrc_passive - d.qfrc_bias + qfrc_applied
    with _mjx_shapes():
        qacc = mjx_smooth.solve_m(mm, d, qfrc_smooth)
        d = d.replace(
            qfrc_applied=qfrc_applied, qfrc_smooth=qfrc_smooth, qacc_smooth=qacc, qacc=qacc
        )
        d = mjx_forward.euler(mm, d)
    return d.qpos, d.qvel


def initial_qpos(plant: Plant, q_exo, q_arm) -> jax.Array:
    """(nq,) joint positions with the exo at ``q_exo`` and the arm at ``q_arm`` (seed order)."""
    lay = plant.layout
    return plant.qpos0.at[lay.exo_qpos].set(q_exo).at[lay.arm_qpos].set(q_arm)


def hinge_jacobian(d: chain.State, joints: np.ndarray, moves: np.ndarray, point) -> jax.Array:
    """(3, 4) translational Jacobian of a world point w.r.t. four hinges.

    Args:
      d: evaluated data (joint axes and anchors current).
      joints: (4,) joint ids, seed order.
      moves: (4,) static bool, whether each joint moves the point's body.
      point: (3,) world point [m].
    """
    axes, anchors = d.xaxis[joints], d.xanchor[joints]
    columns = jnp.cross(axes, point[None, :] - anchors) * jnp.asarray(moves, axes.dtype)[:, None]
    return columns.T


def site_jacobian(plant: Plant, d: chain.State, site: str, point=None) -> jax.Array:
    """(3, 4) Jacobian of a site (or of ``point`` fixed to the site's body)."""
    lay = plant.layout
    joints = lay.exo_jnt if site.startswith(EXO_PREFIX) else lay.arm_jnt
    p = d.site_xpos[lay.site[site]] if point is None else point
    return hinge_jacobian(d, joints, lay.site_joints[site], p)


def exo_gravity_torque(plant: Plant, m: Model, d: chain.State) -> jax.Array:
    """(4,) generalised gravity force on the exo joints, seed order [N m].

    The torque the model's gravity exerts; a compensation applies its negative.
    """
    layout = plant.layout
    axes, anchors = d.xaxis[layout.exo_jnt], d.xanchor[layout.exo_jnt]
    gravity = jnp.asarray(plant.topology.gravity, d.xipos.dtype)
    weight = m.body_mass[:, None] * gravity[None, :]  # (nbody, 3)
    lever = d.xipos[None, :, :] - anchors[:, None, :]  # (4, nbody, 3)
    moment = jnp.cross(lever, weight[None]) * jnp.asarray(layout.exo_gravity_mask)[..., None]
    return jnp.einsum("jk,jk->j", axes, moment.sum(axis=1))


def soft_limit_torque(q, lower, upper, stiffness, width):
    """Smooth penalty torque that pushes ``q`` back inside ``[lower, upper]``.

    Zero well inside the range, ``stiffness * overshoot`` well outside it, and
    smooth across the bounds over a band of ``width`` [rad]; it adds no
    constraint rows to the MuJoCo model.
    """
    push_up = jax.nn.softplus((lower - q) / width)
    push_down = jax.nn.softplus((q - upper) / width)
    return stiffness * width * (push_up - push_down)


def dry_friction_torque(qdot, dry_friction, speed):
    """Smoothed Coulomb friction ``-F tanh(qdot / speed)`` [N m]."""
    return -dry_friction * jnp.tanh(qdot / speed)


def cuff_force(p_arm, v_arm, p_exo, v_exo, stiffness, damping):
    """Force the exo exerts on the arm at one cuff [N] (the F/T sensor reading)."""
    return -stiffness * (p_arm - p_exo) - damping * (v_arm - v_exo)

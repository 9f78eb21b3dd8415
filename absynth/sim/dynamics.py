"""The coupled plant's dynamics, step by step: MJX's kinematics and dynamics of ABLE
and the arm, one explicit step, Jacobians, ABLE's gravity and mass matrix, the joint
stops, dry friction and the cuffs' spring-dampers. Pure JAX on an ``mjx.Model`` and
its ``mjx.Data``; the model itself is built by ``plant``."""

import contextlib
import io

import jax
import jax.numpy as jnp
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when warp is absent
    from mujoco import mjx
    from mujoco.mjx._src import forward as mjx_forward
    from mujoco.mjx._src import smooth as mjx_smooth

from absynth.sim.plant import EXO_PREFIX, GRAVITY, Layout, Plant


def _mjx_shapes():
    """MJX's own code broadcasts across ranks; absynth's (and its tests) need not allow it."""
    return jax.numpy_rank_promotion("allow")


def evaluate(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Position and velocity stages at the current state (kinematics, M, bias)."""
    with _mjx_shapes():
        d = mjx_forward.fwd_position(m, d)
        return mjx_forward.fwd_velocity(m, d)


def advance(m: mjx.Model, d: mjx.Data, qfrc_applied) -> mjx.Data:
    """Finish the step from an evaluated ``d`` under the given joint forces.

    Equivalent to ``mjx.step`` with ``qfrc_applied`` set, for a model with no
    actuators and no constraint rows (which ``build_plant`` checks), but without
    repeating the position and velocity stages the controller already used, and
    without MJX's ``fwd_acceleration``: that also projects ``xfrc_applied`` (body
    wrenches, always zero here) through every body's Jacobian, work XLA cannot
    drop because it does not know the zeros (benchmarks/NOTES.md, v5).
    """
    qfrc_smooth = d.qfrc_passive - d.qfrc_bias + qfrc_applied
    with _mjx_shapes():
        qacc = mjx_smooth.solve_m(m, d, qfrc_smooth)
        d = d.replace(
            qfrc_applied=qfrc_applied, qfrc_smooth=qfrc_smooth, qacc_smooth=qacc, qacc=qacc
        )
        return mjx_forward.euler(m, d)


def initial_data(plant: Plant, q_exo, q_arm) -> mjx.Data:
    """Data at rest with the exo at ``q_exo`` and the arm at ``q_arm`` (seed order)."""
    d, lay = plant.data, plant.layout
    qpos = d.qpos.at[lay.exo_qpos].set(q_exo).at[lay.arm_qpos].set(q_arm)
    return d.replace(qpos=qpos)


def hinge_jacobian(d: mjx.Data, joints: np.ndarray, moves: np.ndarray, point) -> jax.Array:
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


def site_jacobian(plant: Plant, d: mjx.Data, site: str, point=None) -> jax.Array:
    """(3, 4) Jacobian of a site (or of ``point`` fixed to the site's body)."""
    lay = plant.layout
    joints = lay.exo_jnt if site.startswith(EXO_PREFIX) else lay.arm_jnt
    p = d.site_xpos[lay.site[site]] if point is None else point
    return hinge_jacobian(d, joints, lay.site_joints[site], p)


def exo_gravity_torque(m: mjx.Model, d: mjx.Data, layout: Layout) -> jax.Array:
    """(4,) generalised gravity force on the exo joints, seed order [N m].

    The torque gravity exerts; a compensation applies its negative.
    """
    axes, anchors = d.xaxis[layout.exo_jnt], d.xanchor[layout.exo_jnt]
    weight = m.body_mass[:, None] * jnp.asarray(GRAVITY, d.xipos.dtype)[None, :]  # (nbody, 3)
    lever = d.xipos[None, :, :] - anchors[:, None, :]  # (4, nbody, 3)
    moment = jnp.cross(lever, weight[None]) * jnp.asarray(layout.exo_gravity_mask)[..., None]
    return jnp.einsum("jk,jk->j", axes, moment.sum(axis=1))


def mass_matrix(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """(nv, nv) joint-space inertia of an evaluated ``d`` (armature included)."""
    with _mjx_shapes():
        return mjx.full_m(m, d)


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

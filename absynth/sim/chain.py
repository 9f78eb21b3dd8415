"""Rigid-body dynamics of a plant of hinge chains, in closed form for its fixed tree.

ABLE and the arm are two trees of eight hinges and seven bodies. MJX's smooth
stages handle any MuJoCo model: they walk the tree level by level with gathers,
in 6-D spatial algebra, and they are ~60 % of the compiled rollout and most of a
GPU step's ~170 kernels (benchmarks/NOTES.md). Here the same quantities come from
the tree's static structure (numpy masks, read once from the ``mujoco.MjModel``)
and the model's traced fields (``plant.Model``: per-subject lengths, masses,
inertias): forward kinematics as a product of rotations down each chain, each
body's Jacobians from its ancestors' hinge axes, then

* ``M = sum_b m_b Jv_b' Jv_b + Jw_b' I_b Jw_b + diag(armature)``,
* ``qfrc_bias = sum_b Jv_b' m_b (a_b - g) + Jw_b' (I_b alpha_b + w_b x I_b w_b)``,

with ``a_b``, ``alpha_b`` the accelerations at ``qacc = 0`` (the Jacobians' time
derivatives times ``qdot``), and one small Cholesky per tree. It is written as
scalar arithmetic (``sim.scalars``) with the tree's static zeros dropped while tracing, so XLA fuses
it into few kernels: 61 a control step on an H100 for the whole rollout against
MJX's 171, 2.6-3.2x the steps/s (benchmarks/NOTES.md, v6). ``tests/sim/test_chain.py``
holds it to MJX and to MuJoCo C in float64: the same positions, frames, inertia,
bias forces and steps.

Only what such a plant has is supported (``Topology.of`` says so otherwise):
hinge joints, no actuators, constraints or tendons; joint springs and damping are
the passive forces; gravity is the model's.
"""

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from absynth import jaxenv
from absynth.sim import numerics
from absynth.sim.numerics import spd_solve
from absynth.sim.scalars import (
    add,
    apply,
    constant_rotation,
    constant_vector,
    cross,
    dot,
    mul,
    mul_diag,
    plus,
    rotation,
    scale,
    sub,
    times,
    transpose,
    vec,
    vsum,
)


@dataclass(frozen=True)
class Topology:
    """The static tree of a hinge-only model and its constant geometry (never traced)."""

    parent: np.ndarray  # (nbody,) parent body id
    body_joints: tuple  # per body: its joint ids, in MuJoCo's order
    moves: np.ndarray  # (nbody, nv) float: dof j moves body b (j in b or an ancestor)
    frame_moves: np.ndarray  # (nv, nv) float: dof i moves dof j's axis and anchor
    levels: tuple  # the moving bodies by depth in the tree: level 1 first
    site_body: np.ndarray  # (nsite,) body of each site
    trees: tuple  # per kinematic tree: its dofs (M is block diagonal over trees)
    # The constant geometry (what plant.subject_model never writes), as Python floats:
    jnt_axis: tuple  # per joint: its axis in its body's frame
    jnt_pos: tuple  # per joint: its anchor in its body's frame [m]
    qpos0: tuple  # per joint: the reference position [rad]
    body_rot: tuple  # per body: the rotation of its frame in its parent's
    inertia_rot: tuple  # per body: the rotation of its principal axes of inertia
    site_rot: tuple  # per site: the rotation of its frame in its body's
    gravity: tuple  # the model's gravity [m/s^2]

    @staticmethod
    def of(m: mujoco.MjModel) -> "Topology":
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        if m.njnt and (m.jnt_type != hinge).any():
            kinds = sorted({mujoco.mjtJoint(t).name for t in m.jnt_type if t != hinge})
            raise ValueError(f"chain dynamics supports hinge joints only; the model has {kinds}")
        if m.nu or m.neq or m.ntendon:
            raise ValueError("chain dynamics supports no actuators, equalities or tendons")
        if m.nq != m.nv or m.njnt != m.nv:
            raise ValueError(f"chain dynamics needs one dof per joint (nq {m.nq}, nv {m.nv})")
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or not (
            m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        ):
            raise ValueError("chain dynamics steps as MuJoCo's Euler with eulerdamp disabled")
        if m.jnt_limited.any() or m.dof_frictionloss.any():
            raise ValueError("chain dynamics has no constraint rows: no limits, no frictionloss")
        dof_body = m.jnt_bodyid[np.argsort(m.jnt_dofadr)]

        def ancestors_or_self(b):
            out = []
            while b > 0:
                out.append(b)
                b = m.body_parentid[b]
            return set(out)

        moves = np.array(
            [[dof_body[j] in ancestors_or_self(b) for j in range(m.nv)] for b in range(m.nbody)]
        )
        # Dof i moves dof j's frame when i's body is a strict ancestor of j's, or i comes
        # earlier in the same body (MuJoCo applies a body's joints in order).
        frame_moves = np.array(
            [
                [
                    (dof_body[i] in ancestors_or_self(m.body_parentid[dof_body[j]]))
                    or (dof_body[i] == dof_body[j] and i < j)
                    for i in range(m.nv)
                ]
                for j in range(m.nv)
            ]
        )
        depth = [0] * m.nbody
        for b in range(1, m.nbody):  # MuJoCo numbers a parent before its children
            depth[b] = depth[m.body_parentid[b]] + 1
        levels = tuple(
            tuple(b for b in range(1, m.nbody) if depth[b] == d) for d in range(1, max(depth) + 1)
        )
        trees = tuple(
            tuple(int(i) for i in np.flatnonzero(m.dof_treeid == t))
            for t in np.unique(m.dof_treeid)
        )
        return Topology(
            parent=m.body_parentid.copy(),
            body_joints=tuple(
                tuple(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]))
                for b in range(m.nbody)
            ),
            levels=levels,
            moves=moves.astype(float),
            frame_moves=frame_moves.astype(float),
            site_body=m.site_bodyid.copy(),
            trees=trees,
            jnt_axis=tuple(constant_vector(x) for x in m.jnt_axis),
            jnt_pos=tuple(constant_vector(x) for x in m.jnt_pos),
            qpos0=constant_vector(m.qpos0),
            body_rot=tuple(constant_rotation(x) for x in m.body_quat),
            inertia_rot=tuple(constant_rotation(x) for x in m.body_iquat),
            site_rot=tuple(constant_rotation(x) for x in m.site_quat),
            gravity=constant_vector(m.opt.gravity),
        )


class State(NamedTuple):
    """An evaluated state: what the control loop reads (MuJoCo's names and units)."""

    qpos: jax.Array  # (nq,) [rad]
    qvel: jax.Array  # (nv,) [rad/s]
    xpos: jax.Array  # (nbody, 3) body frame origins [m]
    xipos: jax.Array  # (nbody, 3) centres of mass [m]
    xaxis: jax.Array  # (njnt, 3) hinge axes, world
    xanchor: jax.Array  # (njnt, 3) hinge anchors, world [m]
    site_xpos: jax.Array  # (nsite, 3) [m]
    site_xmat: jax.Array  # (nsite, 3, 3)
    qM: jax.Array  # (nv, nv) joint-space inertia, armature included [kg m^2]
    qfrc_bias: jax.Array  # (nv,) gravity, Coriolis and centrifugal forces [N m]
    qfrc_passive: jax.Array  # (nv,) joint springs and damping [N m]
    data: object = None  # MJX's Data where MJX evaluated it (dynamics "mjx"), which it factorises

    @staticmethod
    def floats(m: mujoco.MjModel) -> int:
        """How many numbers the arrays above hold for ``m`` (without ``data``)."""
        return m.nq + 3 * m.nv + m.nv * m.nv + 6 * m.nbody + 6 * m.njnt + 12 * m.nsite


# Fewer lanes than this per device and XLA's CPU code runs faster without the
# stage writes: 2-core CPU, one lane, 2 s reaches, 0.072-0.079 s a reach without
# them against 0.11-0.19 s with, and a compile 4-5 s shorter; level at 4 lanes, the
# writes ahead from 8 (benchmarks/NOTES.md, "v6c").
WRITE_LANES = 8


def _materialiser(lanes=None):
    """How stage results are kept from being recomputed, by the compiler that will run
    them and the lanes (per device) it runs them for (None: many).

    XLA's CPU compiler fuses cheap arithmetic into every consumer and evaluates it
    per output element, so each stage's results are written to memory
    (``numerics.materialise``) before the next reads them, one write per tree
    level: without it every entry of M recomputes the frames (measured: 20-30x
    slower than MJX on a CPU at 256 lanes). Below ``WRITE_LANES`` lanes a step is
    bound by the count of its kernels, not their arithmetic, and the fewer kernels
    of the unwritten form win. XLA's GPU compiler weighs that duplication in its
    own fusion pass, and there the writes cost: H100, 32,768 lanes, 64.8 M steps/s
    and 70 s of compile with them, 108 M and 26 s without (benchmarks/NOTES.md).
    """
    if jaxenv.compute_platform() == "cpu" and (lanes is None or lanes >= WRITE_LANES):
        return numerics.materialise
    return lambda tree: tree


def _array(v, dtype):
    return jnp.stack([jnp.asarray(e, dtype) for e in v])


def _matrix(R, dtype):
    return jnp.stack([_array(row, dtype) for row in R])


# --- the stages -------------------------------------------------------------


def evaluate(m, topo: Topology, qpos, qvel, lanes=None) -> State:
    """Kinematics, joint-space inertia, bias and passive forces at ``(qpos, qvel)``.

    ``m`` is the (per-subject) ``plant.Model``: its lengths, masses, inertias, sites,
    armature and damping are read from it (traced, so a batch of subjects is a batch
    of fields); the constant geometry (axes, frame rotations, gravity) from ``topo``.
    ``lanes``: the lanes per device the program runs (speed only, ``_materialiser``).
    """
    nbody, nv, dtype = len(topo.parent), len(qpos), qpos.dtype
    qd = [qvel[j] for j in range(nv)]
    materialise = _materialiser(lanes)
    q = jnp.stack([qpos[j] - topo.qpos0[j] for j in range(nv)])
    cos, sin = materialise((jnp.cos(q), jnp.sin(q)))
    # Forward kinematics down each chain, a tree level at a time: frames, hinge axes
    # and anchors (MuJoCo's order: a body's joints rotate its frame one after another
    # about their anchors).
    xpos = {0: (0.0, 0.0, 0.0)}
    xmat = {0: ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))}
    xaxis, xanchor = {}, {}
    for level in topo.levels:
        frames = {}
        for b in level:
            p = topo.parent[b]
            pos = add(xpos[p], apply(xmat[p], vec(m.body_pos[b])))
            R = mul(xmat[p], topo.body_rot[b])
            joints = {}
            for j in topo.body_joints[b]:
                axis, offset = topo.jnt_axis[j], topo.jnt_pos[j]
                anchor = add(pos, apply(R, offset))
                joints[j] = (apply(R, axis), anchor)
                R = mul(R, rotation(axis, cos[j], sin[j]))
                pos = sub(anchor, apply(R, offset))
            frames[b] = (pos, R, joints)
        for b, (pos, R, joints) in materialise(frames).items():
            xpos[b], xmat[b] = pos, R
            for j, (axis, anchor) in joints.items():
                xaxis[j], xanchor[j] = axis, anchor
    xipos = {b: add(xpos[b], apply(xmat[b], vec(m.body_ipos[b]))) for b in xpos}
    site_xpos, site_xmat = [], []
    for i, b in enumerate(topo.site_body):
        site_xpos.append(add(xpos[b], apply(xmat[b], vec(m.site_pos[i]))))
        site_xmat.append(mul(xmat[b], topo.site_rot[i]))

    # Each hinge's frame: its angular velocity (the dofs before it), the axis's rate
    # and the anchor's velocity.
    axis_dot, anchor_vel = [], []
    for j in range(nv):
        before = [i for i in range(nv) if topo.frame_moves[j, i]]
        w_frame = vsum([scale(xaxis[i], qd[i]) for i in before])
        axis_dot.append(cross(w_frame, xaxis[j]))
        anchor_vel.append(
            vsum([scale(cross(xaxis[i], sub(xanchor[j], xanchor[i])), qd[i]) for i in before])
        )

    # Body by body: Jacobians at the centre of mass, velocities, accelerations at
    # qacc = 0, the world inertia, the Newton-Euler force and torque at qacc = 0.
    gravity = topo.gravity
    bodies = {}
    for b in range(1, nbody):
        dofs = [j for j in range(nv) if topo.moves[b, j]]
        if not dofs:
            continue
        lever = {j: sub(xipos[b], xanchor[j]) for j in dofs}
        Jv = {j: cross(xaxis[j], lever[j]) for j in dofs}
        v = vsum([scale(Jv[j], qd[j]) for j in dofs])
        w = vsum([scale(xaxis[j], qd[j]) for j in dofs])
        a = vsum(
            [
                scale(
                    add(cross(axis_dot[j], lever[j]), cross(xaxis[j], sub(v, anchor_vel[j]))),
                    qd[j],
                )
                for j in dofs
            ]
        )
        alpha = vsum([scale(axis_dot[j], qd[j]) for j in dofs])
        Ri = mul(xmat[b], topo.inertia_rot[b])
        diag = vec(m.body_inertia[b])
        inertia = mul(tuple(mul_diag(r, diag) for r in Ri), transpose(Ri))
        force = scale(sub(a, gravity), m.body_mass[b])
        torque = add(apply(inertia, alpha), cross(w, apply(inertia, w)))
        I_axis = {j: apply(inertia, xaxis[j]) for j in dofs}
        bodies[b] = (Jv, I_axis, force, torque)
    bodies = materialise(bodies)

    # What each body adds to M and to the bias forces.
    M = {(i, i): m.dof_armature[i] for i in range(nv)}
    bias = [0.0] * nv
    for b, (Jv, I_axis, force, torque) in bodies.items():
        mass = m.body_mass[b]
        for j in Jv:
            bias[j] = plus(bias[j], plus(dot(Jv[j], force), dot(xaxis[j], torque)))
            for i in Jv:
                if i <= j:
                    term = plus(times(mass, dot(Jv[i], Jv[j])), dot(xaxis[i], I_axis[j]))
                    M[i, j] = plus(M[i, j], term) if (i, j) in M else term
    qM = jnp.stack(
        [_array([M.get((min(i, j), max(i, j)), 0.0) for j in range(nv)], dtype) for i in range(nv)]
    )
    passive = -m.dof_damping * qvel - m.jnt_stiffness * (qpos - m.qpos_spring)
    return State(
        qpos=qpos,
        qvel=qvel,
        xpos=jnp.stack([_array(xpos[b], dtype) for b in range(nbody)]),
        xipos=jnp.stack([_array(xipos[b], dtype) for b in range(nbody)]),
        xaxis=jnp.stack([_array(xaxis[j], dtype) for j in range(nv)]),
        xanchor=jnp.stack([_array(xanchor[j], dtype) for j in range(nv)]),
        site_xpos=jnp.stack([_array(x, dtype) for x in site_xpos]),
        site_xmat=jnp.stack([_matrix(R, dtype) for R in site_xmat]),
        qM=qM,
        qfrc_bias=_array(bias, dtype),
        qfrc_passive=passive,
    )


class _Block:
    """``M[dofs][:, dofs]`` read entry by entry (no gather in the program)."""

    def __init__(self, M, dofs):
        self.M, self.dofs = M, dofs

    def __getitem__(self, ij):
        return self.M[self.dofs[ij[0]], self.dofs[ij[1]]]


def acceleration(topo: Topology, s: State, qfrc_applied, lanes=None) -> jax.Array:
    """``qacc = M^-1 (passive - bias + applied)``, one small Cholesky per tree."""
    # Materialised first (on a CPU): fused into the factorisation, each entry of M
    # would be recomputed in every term that reads it.
    M, f = _materialiser(lanes)((s.qM, s.qfrc_passive - s.qfrc_bias + qfrc_applied))
    qacc = [None] * len(f)
    for dofs in topo.trees:
        x = spd_solve(_Block(M, dofs), [f[i] for i in dofs])
        for k, i in enumerate(dofs):
            qacc[i] = x[k]
    return jnp.stack(qacc)


def euler(s: State, qacc, dt):
    """MuJoCo's semi-implicit Euler for hinges (eulerdamp off): ``(qpos, qvel)`` next."""
    qvel = s.qvel + dt * qacc
    return s.qpos + dt * qvel, qvel

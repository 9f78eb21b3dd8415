"""The field as the sampled-data loop ABLE runs, and the gains it takes (host-side).

ABLE updates its motor command once per control period T (1 kHz, the seed's), from
encoder differences low-passed at ``velocity_filter_hz``, and holds it until the next
update; the rollout does the same (``SimConfig.substeps``). Linearised about the start
posture at rest, the exo's links, the cuffs' spring-dampers, the arm with its joint
damping and intrinsic impedance (also a held command of the subject's), and the held
field form one linear sampled-data loop

    z[n+1] = Phi(k) z[n],   z = (exo and arm positions and velocities, the last
                                 encoder reading, the filtered velocity),

with the plant between updates discretised exactly (the zero-order hold's matrix
exponential). The field converges while the spectral radius of ``Phi`` is below 1.

What sets the bound is the exo's own inertia behind the cuffs, not the arm's: at the
frequencies a 1 kHz field oscillates at, the cuffs' springs do not tie the arm to the
exo, so a heavier arm does not raise it as a rigid coupling would
(benchmarks/physics_convergence.py: with the rigid-coupling bound, the heaviest ANSUR
subject's field oscillated at 0.75 of it once the physics step was fine enough).

The accepted gain is the critical one over ``GAIN_MARGIN``: a loop that still
converges at twice the gain, the classic 6 dB margin of sampled-data design
(Franklin, Powell & Workman, Digital Control of Dynamic Systems, 1998).
"""

import functools
from types import SimpleNamespace

import mujoco
import numpy as np
import scipy.linalg

from absynth.sim import controller
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.plant import ARM_PREFIX, EXO_PREFIX, PAPER_JOINTS

GAIN_MARGIN = 2.0  # the critical gain over the accepted one (6 dB)
# What the loop reads of a subject and of the plant (the gain check's distinct cases).
SUBJECT_FIELDS = (
    "height", "mass", "female", "pointer_length", "start_posture", "joint_damping",
    "joint_stiffness", "joint_stiffness_coupling", "co_contraction", "intrinsic_damping_time",
)  # fmt: skip
PLANT_FIELDS = (
    "cuff_stiffness", "cuff_damping", "exo_damping", "friction_id_error", "velocity_filter_hz",
)  # fmt: skip
CUFFS = (("exo_cuff_upper", "arm_cuff_upper"), ("exo_cuff_wrist", "arm_cuff_wrist"))
_BISECTIONS = 26  # in log k over seven decades: to 3e-7 of the gain
_K_FLOOR, _K_CEILING = 1e-2, 1e5  # [N m s/rad] the gains a check brackets


@functools.lru_cache(maxsize=4096)
def _mechanics(height, mass, female, pointer_length, start_posture):
    """``(M, G)`` at the start posture: the (8, 8) joint-space inertia of exo and arm
    [kg m^2] and, per cuff, the (3, 8) Jacobian of the exo's strap point minus the
    arm's (their relative displacement per joint motion), exo joints first."""
    m = plant_lib.compose(height, mass, female, pointer_length=pointer_length, visual=False)
    d = mujoco.MjData(m)

    def dofs(prefix):
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, prefix + j) for j in PAPER_JOINTS]
        return m.jnt_qposadr[ids], m.jnt_dofadr[ids]

    (eq, ed), (aq, ad) = dofs(EXO_PREFIX), dofs(ARM_PREFIX)
    q0 = np.asarray(start_posture, float)
    d.qpos[eq], d.qpos[aq] = q0, q0
    mujoco.mj_forward(m, d)
    order = np.concatenate([ed, ad])
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    G = []
    for exo_site, arm_site in CUFFS:
        e = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, exo_site)
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, arm_site)
        point = d.site_xpos[a].copy()  # strapped here at the start (rollout's cuff rest)
        Je, Ja = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, Je, None, point, m.site_bodyid[e])
        mujoco.mj_jacSite(m, d, Ja, None, a)
        G.append((Je - Ja)[:, order])
    return M[np.ix_(order, order)], np.stack(G)


def _floats(x):
    return tuple(float(v) for v in np.atleast_1d(np.asarray(x, float)))


def loop_matrices(subject, plant_params, control_dt: float):
    """The sampled loop's parts, ``Phi(k) = Phi0 - k * Bfield @ P @ v_est``.

    Returns ``(Phi0, Bfield, v_est)``: the loop at k = 0 (24, 24), the map from a
    held field torque (4,) to the next plant state (16, 4), and the map from the loop's
    state to this update's filtered velocity estimate (4, 24).
    """
    M, G = _mechanics(
        float(subject.height), float(subject.mass), float(subject.female),
        float(subject.pointer_length), _floats(subject.start_posture),
    )  # fmt: skip
    pp = plant_params
    kc, dc = float(pp.cuff_stiffness), float(pp.cuff_damping)
    Kc = kc * np.einsum("cij,cik->jk", G, G)
    Dc = dc * np.einsum("cij,cik->jk", G, G)
    exo_damping = np.broadcast_to(np.asarray(pp.exo_damping, float), (4,))
    Dj = np.diag(np.concatenate([exo_damping, np.broadcast_to(subject.joint_damping, (4,))]))
    Minv = np.linalg.inv(M)
    n, T = 8, float(control_dt)
    # Continuous plant x = (q, v), input u (8,) joint torques held over T.
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ Kc, -Minv @ (Dc + Dj)]])
    B = np.vstack([np.zeros((n, n)), Minv])
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((n, 3 * n))]]) * T)
    Ad, Bd = E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n :]
    # The sampled loop's state z = (x (16), last encoder reading (4), filtered velocity (4)).
    beta = 1.0 - np.exp(-2.0 * np.pi * float(pp.velocity_filter_hz) * T)
    nz = 2 * n + 8
    q_exo = np.zeros((4, nz))
    q_exo[:, :4] = np.eye(4)
    last = np.zeros((4, nz))
    last[:, 2 * n : 2 * n + 4] = np.eye(4)
    filt = np.zeros((4, nz))
    filt[:, 2 * n + 4 :] = np.eye(4)
    v_est = (1.0 - beta) * filt + beta * (q_exo - last) / T  # this update's estimate
    # Held commands: the identified viscous-friction compensation on the estimate, and
    # the subject's intrinsic stiffness and viscosity on the sampled arm state.
    comp = (1.0 + float(pp.friction_id_error)) * exo_damping[:, None] * v_est
    K_i = np.asarray(subj.intrinsic_stiffness(subject, xp=np), float)
    tau_d = float(subject.intrinsic_damping_time)
    arm = np.zeros((4, nz))
    arm[:, 4:8] = -K_i
    arm[:, 12:16] = -K_i * tau_d
    u0 = np.vstack([comp, arm])  # (8, nz) joint torques at k = 0
    Phi0 = np.zeros((nz, nz))
    Phi0[: 2 * n] = np.hstack([Ad, np.zeros((2 * n, 8))]) + Bd @ u0
    Phi0[2 * n : 2 * n + 4] = q_exo
    Phi0[2 * n + 4 :] = v_est
    return Phi0, Bd[:, :4], v_est


def loop_key(subject, plant_params) -> tuple:
    """What the loop reads of a subject and a plant, as a hashable key."""
    return tuple(_floats(getattr(subject, f)) for f in SUBJECT_FIELDS) + tuple(
        _floats(getattr(plant_params, f)) for f in PLANT_FIELDS
    )


@functools.lru_cache(maxsize=4096)
def _loop(key, control_dt):
    subject = dict(zip(SUBJECT_FIELDS, key[: len(SUBJECT_FIELDS)]))
    plant = dict(zip(PLANT_FIELDS, key[len(SUBJECT_FIELDS) :]))
    scalar = lambda d: {k: v[0] if len(v) == 1 else np.asarray(v) for k, v in d.items()}  # noqa: E731
    subject, plant = SimpleNamespace(**scalar(subject)), SimpleNamespace(**scalar(plant))
    return loop_matrices(subject, plant, control_dt)


def critical_gains(people, couplings, control_dt: float, paired: bool = False) -> np.ndarray:
    """(people, couplings) the gain [N m s/rad] at which each C's sampled field stops
    converging, for each ``(subject, plant parameters)`` of ``people``: one bisection on
    the spectral radius over every pair and coupling at once; inf where none below 1e5
    does. ``paired``: ``couplings[i]`` is person i's own (people, 1). (At eps = 0, the
    viscous law with ``K = k P_C`` is this field.)"""
    P = np.stack([projector(C) for C in couplings])
    return critical_scales(people, P, control_dt, paired)


def critical_scales(
    people, viscosities, control_dt: float, paired: bool = False, stiffnesses=None
) -> np.ndarray:
    """(people, viscosities) the factor s at which the held field ``-s (D qdot_est + S
    q_enc)`` stops converging, for each 4 x 4 ``D`` of ``viscosities`` (a projector: s is
    the gain; a viscous law's K: s is how many times K it takes) and ``S`` of
    ``stiffnesses`` (the elastic law's, on the encoder reading; None: none)."""
    loops = [_loop(loop_key(s, pp), float(control_dt)) for s, pp in people]
    Phi0 = np.stack([lp[0] for lp in loops])[:, None]  # (n, 1, 24, 24)
    Bfield = np.stack([lp[1] for lp in loops])[:, None]  # (n, 1, 16, 4)
    v_est = np.stack([lp[2] for lp in loops])[:, None]  # (n, 1, 4, 24)
    P = np.asarray(viscosities, float)  # (c, 4, 4)
    P = P[:, None] if paired else P[None]
    nz = Phi0.shape[-1]
    field = np.zeros((len(loops), P.shape[1], nz, nz))
    field[..., : Bfield.shape[-2], :] = Bfield @ P @ v_est
    if stiffnesses is not None:  # the exo's positions are the loop state's first four
        S = np.asarray(stiffnesses, float)
        S = S[:, None] if paired else S[None]
        field[..., : Bfield.shape[-2], :4] += Bfield @ S
    def stable(k):
        Phi = Phi0 - k[..., None, None] * field
        return np.abs(np.linalg.eigvals(Phi)).max(-1) < 1.0

    shape = field.shape[:2]
    lo, hi = np.full(shape, np.log(_K_FLOOR)), np.full(shape, np.log(_K_CEILING))
    unbounded = stable(np.exp(hi))
    for _ in range(_BISECTIONS):  # in log k: the bounds span decades
        mid = 0.5 * (lo + hi)
        ok = stable(np.exp(mid))
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(unbounded, np.inf, np.exp(hi))


def accepted_gains(people, couplings, control_dt: float, paired: bool = False) -> np.ndarray:
    """(people, couplings) the largest gain the gain check accepts: the critical one
    over ``GAIN_MARGIN`` (``paired`` as for ``critical_gains``)."""
    return critical_gains(people, couplings, control_dt, paired) / GAIN_MARGIN


def control_period_for(person, D, k: float, control_dt: float) -> float:
    """A control period [s] at which the field ``-k D qdot`` (D a projector ``P_C``, or a
    viscous law's form) is accepted for ``(subject, plant parameters)`` (the bound grows
    about as 1 / period: the estimate, shortened until the loop confirms it)."""

    def accepted(period):
        return float(critical_scales([person], [D], period)[0, 0]) / GAIN_MARGIN

    period = control_dt * accepted(control_dt) / k
    for _ in range(30):
        if accepted(period) >= k:
            return period
        period *= 0.8
    return period


def projector(C) -> np.ndarray:
    """``P_C`` (4, 4) of a host C (rows of 4): the constraint field's viscosity per unit
    gain at eps = 0 (``controller.projector``)."""
    return controller.projector(np.asarray(C, float).reshape(-1, 4))

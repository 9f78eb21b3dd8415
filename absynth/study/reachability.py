"""Which targets a subject can reach by its own strategy (host-side, MuJoCo C).

A target is reachable when the subject's natural strategy gets the pointer there:
the synergy-resolved kinematic plan (the minimum-jerk hand path, with the joint
velocity that keeps the synergy ``c . qdot = 0``) is integrated from the start
posture, and must end within ``TOLERANCE`` of the target, stay inside the arm's
anatomical ranges, and keep the synergy well posed (``|c . n| >=
SYNERGY_MARGIN`` for the unit null direction ``n``: below it no null-space motion
can hold the synergy, and the subject's strategy breaks down).
"""

import mujoco
import numpy as np

from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.plant import ARM_PREFIX, PAPER_JOINTS

TOLERANCE = 0.01  # m
SYNERGY_MARGIN = 0.05
# A synergy is infeasible from the start posture when the arm's redundant direction
# barely moves it: |c . n| there below twice the subject's own regularisation, where
# its restoring gain ~1/(c . n) has lost most of its strength (q1-q2, |c . n| = 0.06,
# diverged in every reach: docs/subject_ablation.md).
START_POSTURE_MARGIN = 2 * subj.SYNERGY_REGULARISATION
RANGE_MARGIN = 0.02  # rad inside the anatomical range
_STEPS = 200


def check_targets(subject, offsets):
    """Reachability of target offsets for one subject.

    Args:
      subject: a ``SubjectParams`` of host scalars/arrays.
      offsets: (T, 3) targets relative to the start point [m].

    Returns:
      A list of T strings: ``""`` where reachable, else the reason.
    """
    m = plant_lib.compose(
        subject.height, subject.mass, subject.female, pointer_length=subject.pointer_length
    )
    d = mujoco.MjData(m)
    jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ARM_PREFIX + j) for j in PAPER_JOINTS]
    qadr, dadr = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
    lo, hi = m.jnt_range[jnt, 0] + RANGE_MARGIN, m.jnt_range[jnt, 1] - RANGE_MARGIN
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "arm_pointer")
    c = np.asarray(subject.synergy, float)
    c = c / np.linalg.norm(c)
    q0 = np.asarray(subject.start_posture, float)
    jac = np.zeros((3, m.nv))

    def kinematics(q):
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jac, None, site)
        return d.site_xpos[site].copy(), jac[:, dadr].copy()

    x0, _ = kinematics(q0)
    reasons = []
    for offset in np.asarray(offsets, float):
        target = x0 + offset
        q, reason = q0.copy(), ""
        dt = 1.0 / _STEPS
        for i in range(_STEPS):
            s = (i + 1) / _STEPS
            x, J = kinematics(q)
            x_plan = x0 + (target - x0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
            v_plan = (target - x0) * (30 * s**2 - 60 * s**3 + 30 * s**4)
            n = np.linalg.svd(J)[2][-1]
            if abs(c @ n) < SYNERGY_MARGIN:
                reason = f"the synergy cannot be held there (|c.n| = {abs(c @ n):.3f})"
                break
            A = np.vstack([J, c])
            qdot = np.linalg.solve(A, np.concatenate([v_plan + 20.0 * (x_plan - x), [0.0]]))
            q = q + dt * qdot
            out = np.flatnonzero((q < lo) | (q > hi))
            if out.size:
                reason = f"q{out[0] + 1} leaves its anatomical range"
                break
        if not reason:
            x, _ = kinematics(q)
            if np.linalg.norm(x - target) > TOLERANCE:
                reason = f"beyond reach (misses by {np.linalg.norm(x - target):.3f} m)"
        reasons.append(reason)
    return reasons


def synergy_posedness(subject) -> float:
    """``|c . n|`` at the start posture: how much the arm's redundant direction moves the
    synergy ``c`` (1: all of it; 0: it cannot be held by null-space motion at all)."""
    m = plant_lib.compose(
        subject.height, subject.mass, subject.female, pointer_length=subject.pointer_length
    )
    d = mujoco.MjData(m)
    jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ARM_PREFIX + j) for j in PAPER_JOINTS]
    d.qpos[m.jnt_qposadr[jnt]] = np.asarray(subject.start_posture, float)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jac = np.zeros((3, m.nv))
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "arm_pointer")
    mujoco.mj_jacSite(m, d, jac, None, site)
    n = np.linalg.svd(jac[:, m.jnt_dofadr[jnt]])[2][-1]
    c = np.asarray(subject.synergy, float)
    return float(abs(c @ n) / np.linalg.norm(c))

"""The elastic field (seed eq. 3): its reference reach holds C and ends on the target as
MuJoCo C's kinematics see it, its torque vanishes on the reference, and in a rollout it
imposes the coordination while doing work the constraint field never does."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from absynth.sim import controller, elastic, metrics, rollout
from absynth.sim import subject as subj
from absynth.sim.types import SimConfig
from absynth.study.analysis import reachability

C = np.array([[0.0, 0.75, 0.0, 1.0]])
CFG = SimConfig(duration=1.5, elastic=True)


@pytest.fixture(scope="module")
def runs(plant):
    """One program: the transparent reach and kp = 20, kd = 1, and the reference."""
    scs = [rollout.make_scenario(plant, C=C, kp=kp, kd=kd) for kp, kd in ((0.0, 0.0), (20.0, 1.0))]
    sc = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scs)

    def one(s):
        out = rollout.rollout(plant, CFG, s)
        r = rollout._reach(plant, CFG, s)
        return metrics.outcome_metrics(out, CFG, plant.dt), r.reference.q

    m, q_ref = jax.jit(jax.vmap(one))(sc)
    return {k: np.asarray(v) for k, v in m.items()}, np.asarray(q_ref[0], float)


def test_the_reference_holds_c_and_ends_on_the_target_in_mujoco_c(runs):
    _, q = runs
    c = C[0] / np.linalg.norm(C[0])
    steps = np.diff(q, axis=0)
    assert np.abs(steps @ c).max() <= 1e-5 * np.abs(steps).max()  # C qdot = 0 along it
    arm = reachability.ArmKinematics(subj.healthy())
    start, _ = arm.kinematics(q[0])
    end, _ = arm.kinematics(q[-1])
    np.testing.assert_allclose(end - start, subj.PAPER_TARGET, atol=reachability.TOLERANCE)
    np.testing.assert_allclose(q[0], subj.healthy().start_posture, atol=1e-6)


def test_the_torque_vanishes_on_the_reference_and_the_last_posture_is_held():
    ref = elastic.Reference(q=jnp.asarray(np.linspace([0, 0, 0, 0], [1, 2, 3, 4], 11)),
                            duration=jnp.asarray(0.5))  # fmt: skip
    q, qdot = elastic.at(ref, 0.25)
    np.testing.assert_allclose(q, [0.5, 1.0, 1.5, 2.0], rtol=1e-6)
    np.testing.assert_allclose(qdot, [2.0, 4.0, 6.0, 8.0], rtol=1e-5)
    np.testing.assert_allclose(elastic.field_torque(q, qdot, q, qdot, 30.0, 2.0), 0.0)
    q, qdot = elastic.at(ref, 0.9)
    np.testing.assert_allclose(q, [1, 2, 3, 4])
    np.testing.assert_allclose(qdot, 0.0)


def test_the_elastic_field_imposes_c_and_does_work_where_the_reference_leads(runs):
    """kp = 20: the residual of C falls below the transparent reach's, and the field's
    power is positive (it pushes the arm along a path fixed in advance), where the
    constraint field's is never positive (tests/sim/test_controller.py)."""
    m, _ = runs
    assert m["mean_power"][0] == 0.0 and not m["diverged"].any()
    assert m["constraint_residual"][1] < 0.6 * m["constraint_residual"][0]
    assert m["mean_power"][1] > 0.0


def test_the_field_off_zeroes_every_laws_gains():
    p = controller.field(k=1.0, K=np.eye(4), kp=2.0, kd=3.0)
    off = controller.off(p, True, np)
    assert not any(np.any(getattr(off, g)) for g in controller.GAINS)
    np.testing.assert_array_equal(off.C, p.C)

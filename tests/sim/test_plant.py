"""The plant: composition per subject, its step against MuJoCo C, kinematic helpers."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from absynth.sim import anthropometry, dynamics
from absynth.sim import plant as plant_lib

# absynth's step (float64, either dynamics) against MuJoCo C after a few hundred steps.
STEP_VS_C_ATOL = 1e-8
# Fields written by MjSpec and by subject_model are the same numbers.
FIELD_ATOL = 1e-12

SUBJECT = dict(
    height=1.62, mass=58.0, female=1.0, misalignment=(0.01, -0.015, 0.02), pointer_length=0.12
)


@pytest.fixture(scope="module")
def plant64():
    # Built in float64, returned outside the context: a yield inside it would leave
    # float64 on for every later test of the module.
    with jax.enable_x64(True):
        plant = plant_lib.build_plant()
    return plant


@pytest.fixture(scope="module")
def composed():
    return plant_lib.compose(**SUBJECT)


def _subject_model(p):
    seg = anthropometry.segments(SUBJECT["height"], SUBJECT["mass"], SUBJECT["female"])
    return plant_lib.subject_model(
        p,
        seg,
        jnp.asarray(SUBJECT["misalignment"]),
        SUBJECT["pointer_length"],
        p.defaults.exo_damping,
        0.1 * jnp.ones(4),
    )


def test_layout_names_the_seed_joint_order(plant):
    m, lay = plant.mj_model, plant.layout
    names = [m.joint(j).name for j in lay.exo_jnt] + [m.joint(j).name for j in lay.arm_jnt]
    assert names == [
        "exo_abduction",
        "exo_rotation",
        "exo_flexion",
        "exo_elbow",
        "arm_abduction",
        "arm_rotation",
        "arm_flexion",
        "arm_elbow",
    ]
    assert m.nu == 0 and m.neq == 0


def test_no_constraint_rows_anywhere(composed):
    d = mujoco.MjData(composed)
    rng = np.random.default_rng(0)
    for _ in range(5):
        d.qpos[:] = rng.uniform(-2.5, 2.5, composed.nq)  # far outside any range
        mujoco.mj_forward(composed, d)
        assert d.nefc == 0 and d.ncon == 0


@pytest.mark.quick
def test_subject_fields_match_the_mjspec_composition(plant64, composed):
    with jax.enable_x64(True):
        m = _subject_model(plant64)
    for field in (
        "body_pos",
        "body_ipos",
        "body_mass",
        "body_inertia",
        "body_subtreemass",
        "site_pos",
    ):
        np.testing.assert_allclose(
            np.asarray(getattr(m, field)), getattr(composed, field), atol=FIELD_ATOL, err_msg=field
        )


def test_arm_template_holds_de_leva_for_the_nominal_subject():
    spec = mujoco.MjSpec.from_file(str(plant_lib.model_path("arm.xml")))
    seg = anthropometry.segments(1.75, 75.0, 0.0)
    for i, name in enumerate(anthropometry.SEGMENTS):
        body = spec.body(name)
        np.testing.assert_allclose(body.mass, seg.mass[i], rtol=1e-3, err_msg=name)
        np.testing.assert_allclose(-body.ipos[2], seg.com[i], rtol=1e-3, err_msg=name)
        np.testing.assert_allclose(body.inertia, seg.inertia[i], rtol=2e-3, err_msg=name)
    np.testing.assert_allclose(-spec.body("forearm").pos[2], seg.length[0], rtol=1e-3)
    np.testing.assert_allclose(-spec.body("hand").pos[2], seg.length[1], rtol=1e-3)


@pytest.mark.parametrize("dyn", sorted(dynamics.DYNAMICS))
def test_steps_like_mujoco_c(plant64, composed, dyn):
    """Same state, same applied joint forces, 300 steps: absynth's split step == C."""
    rng = np.random.default_rng(1)
    qpos = rng.uniform(-0.5, 0.5, composed.nq) + np.r_[0.4, -0.2, -0.4, 1.6, 0.4, -0.2, -0.4, 1.6]
    qvel = rng.normal(scale=0.5, size=composed.nv)
    qfrc = rng.normal(scale=1.0, size=composed.nv)
    steps = 300

    d = mujoco.MjData(composed)
    d.qpos[:], d.qvel[:], d.qfrc_applied[:] = qpos, qvel, qfrc
    for _ in range(steps):
        mujoco.mj_step(composed, d)

    with jax.enable_x64(True):
        m = _subject_model(plant64)

        def step(x, _):
            s = dynamics.evaluate(plant64, m, *x, dynamics=dyn)
            return dynamics.advance(plant64, m, s, jnp.asarray(qfrc)), None

        x, _ = jax.jit(lambda x: jax.lax.scan(step, x, None, length=steps))(
            (jnp.asarray(qpos), jnp.asarray(qvel))
        )
    np.testing.assert_allclose(np.asarray(x[0]), d.qpos, atol=STEP_VS_C_ATOL, err_msg="qpos")
    np.testing.assert_allclose(np.asarray(x[1]), d.qvel, atol=STEP_VS_C_ATOL * 100, err_msg="qvel")


def test_jacobians_and_gravity_match_mujoco_c(plant64, composed):
    rng = np.random.default_rng(2)
    qpos = rng.uniform(-1.0, 1.0, composed.nq)
    d = mujoco.MjData(composed)
    d.qpos[:] = qpos
    mujoco.mj_forward(composed, d)  # qvel = 0: qfrc_bias is gravity alone
    lay = plant64.layout
    sid = lay.site["exo_cuff_wrist"]
    # A point fixed to the body but off the site (a cuff's rest offset).
    point = d.site_xpos[sid] + d.site_xmat[sid].reshape(3, 3) @ np.array([0.01, -0.02, 0.005])
    sites = ("exo_cuff_upper", "exo_cuff_wrist", "arm_cuff_upper", "arm_pointer")

    @jax.jit  # one program, not op by op
    def kinematics(m, qpos, point):
        dx = dynamics.evaluate(plant64, m, qpos, jnp.zeros_like(qpos))
        jacobians = {site: dynamics.site_jacobian(plant64, dx, site) for site in sites}
        off_site = dynamics.site_jacobian(plant64, dx, "exo_cuff_wrist", point)
        return dynamics.exo_gravity_torque(plant64, m, dx), jacobians, off_site

    with jax.enable_x64(True):
        gravity, jacobians, off_site = kinematics(
            _subject_model(plant64), jnp.asarray(qpos), jnp.asarray(point)
        )
    np.testing.assert_allclose(gravity, -d.qfrc_bias[lay.exo_dof], atol=1e-10)
    for site in sites:
        jacp = np.zeros((3, composed.nv))
        mujoco.mj_jacSite(composed, d, jacp, None, lay.site[site])
        dofs = lay.exo_dof if site.startswith("exo_") else lay.arm_dof
        np.testing.assert_allclose(jacobians[site], jacp[:, dofs], atol=1e-12, err_msg=site)
    jacp = np.zeros((3, composed.nv))
    mujoco.mj_jac(composed, d, jacp, None, point, composed.site_bodyid[sid])
    np.testing.assert_allclose(off_site, jacp[:, lay.exo_dof], atol=1e-12)


def test_cuff_force_is_a_spring_damper():
    f = dynamics.cuff_force(
        jnp.array([0.01, 0.0, 0.0]),
        jnp.zeros(3),
        jnp.zeros(3),
        jnp.array([0.0, 0.1, 0.0]),
        2000.0,
        20.0,
    )
    np.testing.assert_allclose(f, [-20.0, 2.0, 0.0], rtol=1e-6)


def test_the_chain_dynamics_never_imports_mjx():
    """A rollout with the default dynamics traces without MJX in the process (importing
    it takes seconds on a GPU host); asking for MJX's copy imports it, and only then,
    in the float type the plant was built in."""
    code = (
        "import sys, jax; from absynth.sim import plant, rollout, types; "
        "p = plant.build_plant(); sc = rollout.make_scenario(p); "
        "out = jax.eval_shape(lambda: rollout.rollout(p, types.SimConfig(duration=0.01), sc)); "
        "before = 'mujoco.mjx' in sys.modules; p.mjx; "
        "jax.config.update('jax_enable_x64', True); wide = plant.build_plant(); "
        "jax.config.update('jax_enable_x64', False); "
        "print(before, 'mujoco.mjx' in sys.modules, out.hand.shape[-1], "
        "wide.mjx[0].body_mass.dtype, wide.mjx[1].qpos.dtype)"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert done.stdout.split() == ["False", "True", "3", "float64", "float64"], done.stderr[-2000:]

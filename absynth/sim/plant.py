"""The plant: ABLE and a human arm, composed per subject, put on the device by MJX.

``models/able.xml`` (the exoskeleton) and ``models/arm.xml`` (the arm template)
are composed with ``mujoco.MjSpec``: the arm is attached at ABLE's shoulder
centre plus the subject's misalignment, scaled by de Leva's tables, and ABLE's
tubes and cuffs are adjusted to the subject's segment lengths, as ABLE's are.
Two kinematic trees result, coupled only by the cuffs: 3-D translational
spring-dampers between an exo site and an arm site (rotations passive, as ABLE's
passive fixation DOFs make them). The cuff force is the simulated F/T reading.

The rollout steps it with ``absynth.sim.chain`` (closed form for its two hinge
chains, from the static ``Topology`` read here) or with MJX's general stages
(``SimConfig.dynamics``). Sweeping a subject does not recompile: ``subject_model`` writes the same
per-subject numbers into the traced fields of the template (``Model``) inside the
traced rollout, so a vmapped batch of subjects is a batch of model fields. MJX's copy
of the model is made, and MJX imported, only where its stages run (``Plant.mjx``).

Everything indexed by joint here is in the seed's order (q1 abduction, q2
internal rotation, q3 flexion, q4 elbow), whatever MuJoCo's tree order is.
"""

import contextlib
import functools
import io
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from absynth.sim import anthropometry, chain
from absynth.sim.params import Assumption, Info, check_assumptions, check_table

PAPER_JOINTS = ("abduction", "rotation", "flexion", "elbow")
EXO_PREFIX, ARM_PREFIX = "exo_", "arm_"

# Where the cuffs sit, as fractions of the subject's segment lengths from the
# proximal joint: upper-arm cuff above the elbow, wrist cuff at the wrist.
CUFF_UPPER_FRACTION = 0.75
CUFF_WRIST_FRACTION = 0.95
ROD_STUB = 0.005  # [m] the shortest pointer rod MuJoCo is given (a tip inside the hand)
# Control and integration period [s]: the seed's 1 kHz low-level loop.
DEFAULT_DT = 0.001
# Centres of mass of ABLE's adjustable tubes, as fractions of the tube length.
EXO_UPPER_COM_FRACTION = 0.5
EXO_FOREARM_COM_FRACTION = 0.4


def model_path(name: str):
    """Path of a shipped MJCF file (``able.xml`` or ``arm.xml``)."""
    try:
        return resources.files("absynth.models") / name
    except ModuleNotFoundError:  # a source checkout on the path, not installed
        return Path(__file__).resolve().parents[2] / "models" / name


# --- parameters and the model's index layout --------------------------------


class PlantParams(NamedTuple):
    """Exoskeleton, low-level loop and coupling parameters of one rollout.

    Attributes:
      gravity_id_error: relative error of the identified exo gravity model [-];
        the compensation applies ``(1 + e)`` times the true gravity torque.
      friction_id_error: relative error of the identified viscous friction [-].
      exo_damping: (4,) true viscous joint friction [N m s/rad].
      dry_friction: (4,) Coulomb friction, never compensated [N m].
      dry_friction_speed: speed over which dry friction is smoothed [rad/s].
      torque_limit: (4,) motor torque saturation [N m].
      cuff_stiffness: translational stiffness of each cuff [N/m].
      cuff_damping: translational damping of each cuff [N s/m].
      misalignment: (3,) human shoulder centre minus exo shoulder centre [m].
      encoder_resolution: joint encoder quantum [rad].
      velocity_filter_hz: cut-off of the first-order filter on the
        differentiated encoder signal [Hz].
      limit_stiffness: stiffness of the smooth joint-limit penalties [N m/rad].
      limit_width: width of the penalties' smooth onset [rad].
    """

    gravity_id_error: jax.Array
    friction_id_error: jax.Array
    exo_damping: jax.Array
    dry_friction: jax.Array
    dry_friction_speed: jax.Array
    torque_limit: jax.Array
    cuff_stiffness: jax.Array
    cuff_damping: jax.Array
    misalignment: jax.Array
    encoder_resolution: jax.Array
    velocity_filter_hz: jax.Array
    limit_stiffness: jax.Array
    limit_width: jax.Array


PLANT_INFO = {
    "gravity_id_error": Info("-", -1.0, 1.0, "relative error of the identified gravity"),
    "friction_id_error": Info("-", -1.0, 1.0, "relative error of the identified friction"),
    "exo_damping": Info("N m s/rad", 0.0, 10.0, "true viscous friction", shape=(4,)),
    "dry_friction": Info("N m", 0.0, 10.0, "uncompensated Coulomb friction", shape=(4,)),
    "dry_friction_speed": Info("rad/s", 0.0, 1.0, "dry-friction smoothing speed", open_low=True),
    "torque_limit": Info("N m", 0.0, 500.0, "motor saturation", open_low=True, shape=(4,)),
    "cuff_stiffness": Info("N/m", 0.0, 1e5, "translational cuff stiffness", open_low=True),
    "cuff_damping": Info("N s/m", 0.0, 1e3, "translational cuff damping"),
    "misalignment": Info("m", -0.1, 0.1, "human minus exo shoulder centre", shape=(3,)),
    "encoder_resolution": Info("rad", 0.0, 0.01, "encoder quantum", open_low=True),
    "velocity_filter_hz": Info("Hz", 0.0, 500.0, "velocity filter cut-off", open_low=True),
    "limit_stiffness": Info("N m/rad", 0.0, 1000.0, "joint-limit penalty stiffness"),
    "limit_width": Info("rad", 0.0, 0.5, "joint-limit penalty onset", open_low=True),
}
check_table(PLANT_INFO, PlantParams._fields, "PlantParams")

# The plant's assumed values (ABLE's numbers are not published in a form at hand:
# models/able.xml marks its own ASSUMED), each with a range a referee would accept.
PLANT_ASSUMPTIONS = {
    "gravity_id_error": Assumption(-0.1, 0.1, "assumed: the seed's compensation is 'partial'"),
    "friction_id_error": Assumption(-0.5, 0.2, "assumed: the identified viscous friction low"),
    "exo_damping": Assumption(0.5, 2.0, "assumed: as models/able.xml", factor=True),
    "dry_friction": Assumption(
        0.5, 2.0, "assumed: as models/able.xml; never compensated", factor=True
    ),
    "dry_friction_speed": Assumption(
        0.005, 0.05, "assumed: the tanh smoothing of Coulomb friction"
    ),
    "cuff_stiffness": Assumption(
        2100.0, 4500.0, "literature: upper-arm interface, 2.1-4.5 N/mm (Schiebl et al. 2025)"
    ),
    "cuff_damping": Assumption(5.0, 60.0, "assumed: the cuffs and soft tissue"),
    "velocity_filter_hz": Assumption(
        20.0, 100.0, "assumed: the differentiated velocity's low-pass"
    ),
}
check_assumptions(PLANT_ASSUMPTIONS, PlantParams._fields, "PlantParams")


@dataclass(frozen=True)
class Layout:
    """Static indices into the composed model (numpy, never traced)."""

    exo_qpos: np.ndarray  # (4,) qpos address of each exo joint, seed order
    exo_dof: np.ndarray
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    exo_jnt: np.ndarray  # (4,) joint ids, seed order
    arm_jnt: np.ndarray
    body: dict  # name -> id
    site: dict  # name -> id
    site_joints: dict  # site name -> (4,) bool: which seed-order joints of its tree move it
    exo_gravity_mask: np.ndarray  # (4, nbody): bodies moved by each exo joint
    nv: int

    @staticmethod
    def of(m: mujoco.MjModel) -> "Layout":
        def jid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        exo_jnt = np.array([jid(EXO_PREFIX + j) for j in PAPER_JOINTS])
        arm_jnt = np.array([jid(ARM_PREFIX + j) for j in PAPER_JOINTS])
        if (exo_jnt < 0).any() or (arm_jnt < 0).any():
            raise ValueError("composed model lacks one of the joints " + ", ".join(PAPER_JOINTS))
        body = {m.body(i).name: i for i in range(m.nbody)}
        site = {m.site(i).name: i for i in range(m.nsite)}

        def ancestors(b):
            out = set()
            while b > 0:
                out.add(b)
                b = m.body_parentid[b]
            return out

        site_joints = {}
        for name, sid in site.items():
            up = ancestors(m.site_bodyid[sid])
            tree = exo_jnt if name.startswith(EXO_PREFIX) else arm_jnt
            site_joints[name] = np.array([m.jnt_bodyid[j] in up for j in tree])
        gravity_mask = np.array(
            [[m.jnt_bodyid[j] in ancestors(b) for b in range(m.nbody)] for j in exo_jnt]
        )
        return Layout(
            exo_qpos=m.jnt_qposadr[exo_jnt],
            exo_dof=m.jnt_dofadr[exo_jnt],
            arm_qpos=m.jnt_qposadr[arm_jnt],
            arm_dof=m.jnt_dofadr[arm_jnt],
            exo_jnt=exo_jnt,
            arm_jnt=arm_jnt,
            body=body,
            site=site,
            site_joints=site_joints,
            exo_gravity_mask=gravity_mask,
            nv=m.nv,
        )


# --- composing the model, per subject ---------------------------------------


def compose(
    height=1.75,
    mass=75.0,
    female=0.0,
    misalignment=(0.0, 0.0, 0.0),
    pointer_length=0.15,
    visual=True,
) -> mujoco.MjModel:
    """Compose ABLE and a subject's arm with MjSpec and compile them.

    Args:
      height: subject stature [m].
      mass: subject body mass [kg].
      female: 0 male table, 1 female table (de Leva), blends in between.
      misalignment: (3,) human shoulder centre minus ABLE's [m].
      pointer_length: rod tip beyond the wrist, along the forearm [m].
      visual: keep the capsules that draw the arm and the exo. They carry no mass
        (inertias are explicit) and touch nothing, so the simulated model drops
        them: MJX would otherwise place every geom at every step.

    Returns:
      The compiled ``mujoco.MjModel`` (exo joints first, arm joints prefixed ``arm_``).
    """
    length, seg_mass, com, inertia = anthropometry.segments(
        float(height), float(mass), float(female), xp=np
    )
    upper, fore = length[0], length[1]

    arm = mujoco.MjSpec.from_file(str(model_path("arm.xml")))
    for i, name in enumerate(anthropometry.SEGMENTS):
        b = arm.body(name)
        b.mass, b.ipos, b.inertia = seg_mass[i], [0.0, 0.0, -com[i]], inertia[i]
    arm.body("forearm").pos = [0.0, 0.0, -upper]
    arm.body("hand").pos = [0.0, 0.0, -fore]
    arm.site("cuff_upper").pos = [0.0, 0.0, -CUFF_UPPER_FRACTION * upper]
    arm.site("cuff_wrist").pos = [0.0, 0.0, -CUFF_WRIST_FRACTION * fore]
    arm.site("wrist").pos = [0.0, 0.0, -fore]
    arm.site("pointer").pos = [0.0, 0.0, -pointer_length]
    _scale_capsule(arm.body("upper_arm").first_geom(), upper)
    _scale_capsule(arm.body("forearm").first_geom(), fore)
    hand_geoms = arm.body("hand").geoms
    _scale_capsule(hand_geoms[0], length[2])
    # The rod from the hand's end to the pointer's tip (a tip inside the hand: a stub, as
    # MuJoCo refuses a rod of no length).
    tip = max(pointer_length, length[2] + ROD_STUB)
    hand_geoms[1].fromto = [0.0, 0.0, -length[2], 0.0, 0.0, -tip]

    exo = mujoco.MjSpec.from_file(str(model_path("able.xml")))
    upper_tube, fore_tube = exo.body("exo_upper_arm"), exo.body("exo_forearm")
    upper_tube.ipos = [upper_tube.ipos[0], upper_tube.ipos[1], -EXO_UPPER_COM_FRACTION * upper]
    fore_tube.ipos = [fore_tube.ipos[0], fore_tube.ipos[1], -EXO_FOREARM_COM_FRACTION * fore]
    fore_tube.pos = [0.0, 0.0, -upper]
    exo.site("exo_cuff_upper").pos = [0.0, 0.0, -CUFF_UPPER_FRACTION * upper]
    exo.site("exo_cuff_wrist").pos = [0.0, 0.0, -CUFF_WRIST_FRACTION * fore]
    _scale_capsule(upper_tube.first_geom(), upper)
    _scale_capsule(fore_tube.first_geom(), fore)

    shoulder = exo.worldbody.add_frame(pos=list(np.asarray(misalignment, dtype=float)))
    exo.attach(arm, frame=shoulder, prefix=ARM_PREFIX)
    if not visual:
        for geom in exo.geoms:
            exo.delete(geom)
    return exo.compile()


def _scale_capsule(geom, length):
    x0, y0, z0 = geom.fromto[:3]
    geom.fromto = [x0, y0, z0, geom.fromto[3], geom.fromto[4], z0 - length]


class Model(NamedTuple):
    """The model's fields a rollout reads as arrays (MuJoCo's names and units): what
    ``subject_model`` writes per subject, and the passive-force constants. Traced, so a
    batch of subjects is a batch of these; everything else about the model is static
    (``chain.Topology``, ``Layout``)."""

    body_pos: jax.Array  # (nbody, 3) [m]
    body_ipos: jax.Array  # (nbody, 3) centres of mass in the body frames [m]
    body_mass: jax.Array  # (nbody,) [kg]
    body_inertia: jax.Array  # (nbody, 3) principal moments [kg m^2]
    body_subtreemass: jax.Array  # (nbody,) [kg] (MJX's stages read it)
    site_pos: jax.Array  # (nsite, 3) [m]
    dof_damping: jax.Array  # (nv,) [N m s/rad]
    dof_armature: jax.Array  # (nv,) [kg m^2]
    jnt_stiffness: jax.Array  # (njnt,) [N m/rad]
    qpos_spring: jax.Array  # (nq,) [rad]

    @staticmethod
    def of(m: mujoco.MjModel, device=None) -> "Model":
        return Model(*(jax.device_put(getattr(m, name), device) for name in Model._fields))


def _import_mjx():
    with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when warp is absent
        from mujoco import mjx
    return mjx


@dataclass(frozen=True)
class Plant:
    """A composed template model, its traced fields, indices and default parameters."""

    mj_model: mujoco.MjModel
    model: Model  # the template's fields (the nominal subject's)
    qpos0: jax.Array  # (nq,) MuJoCo's qpos0, which initial_qpos writes a start posture into [rad]
    layout: Layout
    topology: chain.Topology  # the static tree the closed-form dynamics walks
    exo_range: np.ndarray  # (4, 2) mechanical stops, seed order [rad]
    arm_range: np.ndarray  # (4, 2) anatomical range, seed order [rad]
    defaults: PlantParams

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep)

    @functools.cached_property
    def mjx(self):
        """MJX's copy of the template, ``(mjx.Model, mjx.Data at rest)``, made on first
        use. Only ``SimConfig.dynamics = "mjx"`` reads it, and importing MJX costs 0.6 s
        on a 2-core CPU and 2.9 s on an H100 host (its collision modules import
        trimesh; benchmarks/NOTES.md, v7), so the chain's commands never import it."""
        mjx = _import_mjx()
        # This process's own device: under jax.distributed, jax.devices()[0] may be
        # another host's. Made eagerly even when first asked for inside a trace, in
        # the float type the plant was built in.
        device = jax.local_devices()[0]
        wide = self.qpos0.dtype == np.float64
        with jax.ensure_compile_time_eval(), jax.enable_x64(wide):
            return (
                mjx.put_model(self.mj_model, device=device, impl="jax"),
                mjx.make_data(self.mj_model, device=device, impl="jax"),
            )

    def mjx_model(self, m: Model):
        """MJX's model with one subject's fields ``m`` (``subject_model``) in it."""
        return self.mjx[0].replace(**m._asdict())


def _defaults(mj_model: mujoco.MjModel, layout: "Layout") -> PlantParams:
    """The plant's default parameters (host arrays), read from the composed model."""
    # One line of provenance per value, as for the subject: ABLE's physical numbers are
    # not published in a form at hand (models/able.xml marks each of its own ASSUMED).
    return PlantParams(
        # assumed: the seed compensates gravity from an identified model, "only partial"
        gravity_id_error=0.05,
        # assumed: the identified viscous friction 20 % low, so some drag is left
        friction_id_error=-0.2,
        exo_damping=mj_model.dof_damping[layout.exo_dof].copy(),  # assumed (able.xml)
        dry_friction=np.array(mj_model.numeric("dry_friction").data),  # assumed (able.xml)
        dry_friction_speed=0.02,  # assumed: the tanh smoothing of Coulomb friction [rad/s]
        torque_limit=np.array(mj_model.numeric("torque_limit").data),  # assumed (able.xml)
        # literature: the upper-arm interface's median translational stiffnesses, 2.1-4.5
        # N/mm by direction, mean 3.0 (Schiebl et al. 2025, Sensors 25:4605); wrist: assumed
        cuff_stiffness=3000.0,
        cuff_damping=20.0,  # assumed
        misalignment=np.zeros(3),  # assumed: shoulder centres aligned
        encoder_resolution=1e-5,  # assumed: a high-resolution joint encoder [rad]
        velocity_filter_hz=50.0,  # assumed: the differentiated velocity's low-pass
        # assumed: soft stops (smooth penalties, no constraint rows; ABLE's are not described)
        limit_stiffness=20.0,
        limit_width=0.05,  # assumed
    )


@functools.lru_cache(maxsize=1)
def default_params() -> PlantParams:
    """The plant's default parameters (host arrays), without building a ``Plant`` (no
    device work): for host-side analysis such as the gain check."""
    mj_model = compose(visual=False)
    return _defaults(mj_model, Layout.of(mj_model))


def build_plant(dt: float = DEFAULT_DT, sparse_inertia=None) -> Plant:
    """Compose the nominal subject's model, put it on the device, read defaults.

    Args:
      dt: the robot's control period [s] (``SimConfig.substeps`` physics steps each).
      sparse_inertia: with ``SimConfig.dynamics = "mjx"``, factorise the joint-space
        inertia sparsely (the chain dynamics factorises each tree itself). MJX's sparse
        path is index arithmetic that fuses; its dense path calls a batched
        Cholesky kernel per step. Default (None): sparse on a GPU, dense on a
        CPU, where the dense LAPACK call is the faster (benchmarks/NOTES.md).
    """
    mj_model = compose(visual=False)
    if mj_model.nu or mj_model.neq or mj_model.ntendon:
        raise ValueError("absynth's plant must have no actuators, equalities or tendons")
    mj_model.opt.timestep = dt
    if sparse_inertia is None:
        sparse_inertia = jax.default_backend() == "gpu"
    mj_model.opt.jacobian = (
        mujoco.mjtJacobian.mjJAC_SPARSE if sparse_inertia else mujoco.mjtJacobian.mjJAC_DENSE
    )
    layout = Layout.of(mj_model)
    defaults = _defaults(mj_model, layout)
    # This process's own device: under jax.distributed, jax.devices()[0] may be another host's.
    device = jax.local_devices()[0]
    return Plant(
        mj_model=mj_model,
        model=Model.of(mj_model, device),
        qpos0=jax.device_put(mj_model.qpos0, device),
        layout=layout,
        topology=chain.Topology.of(mj_model),
        exo_range=mj_model.jnt_range[layout.exo_jnt].copy(),
        arm_range=mj_model.jnt_range[layout.arm_jnt].copy(),
        defaults=defaults,
    )


def subject_model(
    plant: Plant,
    seg: anthropometry.Segments,
    misalignment,
    pointer_length,
    exo_damping,
    arm_damping,
) -> Model:
    """The template's fields with one subject's numbers in them.

    The same numbers ``compose`` writes through MjSpec, written here into the
    traced fields (body_pos, body_ipos, body_mass, body_inertia, site_pos,
    dof_damping, body_subtreemass), so that vmapping over subjects batches the
    model instead of recompiling it.
    """
    m, lay = plant.model, plant.layout
    b, s = lay.body, lay.site
    upper, fore = seg.length[0], seg.length[1]
    zero = jnp.zeros_like(upper)

    def down(z):  # a point on a segment axis, below its proximal joint
        return jnp.stack([zero, zero, -z])

    arm_bodies = [b[ARM_PREFIX + name] for name in anthropometry.SEGMENTS]
    body_pos = m.body_pos.at[b["exo_forearm"]].set(down(upper))
    body_pos = body_pos.at[arm_bodies[0]].set(jnp.asarray(misalignment, body_pos.dtype))
    body_pos = body_pos.at[arm_bodies[1]].set(down(upper))
    body_pos = body_pos.at[arm_bodies[2]].set(down(fore))

    body_ipos = m.body_ipos.at[b["exo_upper_arm"], 2].set(-EXO_UPPER_COM_FRACTION * upper)
    body_ipos = body_ipos.at[b["exo_forearm"], 2].set(-EXO_FOREARM_COM_FRACTION * fore)
    body_ipos = body_ipos.at[np.array(arm_bodies)].set(
        jnp.stack([jnp.zeros(3), jnp.zeros(3), -seg.com], axis=1)
    )
    body_mass = m.body_mass.at[np.array(arm_bodies)].set(seg.mass)
    body_inertia = m.body_inertia.at[np.array(arm_bodies)].set(seg.inertia)

    site_pos = m.site_pos
    for name, z in (
        ("exo_cuff_upper", CUFF_UPPER_FRACTION * upper),
        ("exo_cuff_wrist", CUFF_WRIST_FRACTION * fore),
        ("arm_cuff_upper", CUFF_UPPER_FRACTION * upper),
        ("arm_cuff_wrist", CUFF_WRIST_FRACTION * fore),
        ("arm_wrist", fore),
        ("arm_pointer", pointer_length),
    ):
        site_pos = site_pos.at[s[name]].set(down(z))

    dof_damping = m.dof_damping.at[lay.exo_dof].set(exo_damping)
    dof_damping = dof_damping.at[lay.arm_dof].set(arm_damping)
    return m._replace(
        body_pos=body_pos,
        body_ipos=body_ipos,
        body_mass=body_mass,
        body_inertia=body_inertia,
        body_subtreemass=_subtree_mass(plant.topology.parent, body_mass),
        site_pos=site_pos,
        dof_damping=dof_damping,
    )


def _subtree_mass(parent: np.ndarray, body_mass):
    total = body_mass
    for child in range(len(parent) - 1, 0, -1):  # children have larger ids than parents
        total = total.at[parent[child]].add(total[child])
    return total

"""Sweep files: expansion into a plan, and a clear refusal of every kind of bad input."""

import numpy as np
import pytest

from absynth.store import tomlfile
from absynth.study.config import grid, sweep_file
from absynth.study.config.schema import ConfigError

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second


def no_check(subject, offsets):
    return [""] * len(offsets)


def make(text, overrides=()):
    return grid.make_plan(sweep_file.loads(text, overrides), check=no_check)


BASE = """
[run]
name = "t"
seed = 3
repetitions = 2
[controller]
k = [0.0, 0.5, 1.0]
eps = { linspace = [0.0, 1.0, 2] }
C = [[[0, 0.75, 0, 1]], [[0, 1, 0, 3]]]
[subject]
height = [1.6, 1.8]
[targets]
points = [[0.1, 0.3, -0.2], [0.05, 0.2, -0.1]]
"""


def test_grid_expansion_dims_and_order():
    p = make(BASE)
    assert p.dims == ("k", "eps", "C", "height", "target", "rep")
    assert p.shape == (3, 2, 2, 2, 2, 2)
    assert p.n_points == 96
    # References drop the controller axes: height x target x rep.
    assert p.ref_shape == (2, 2, 2) and p.n_refs == 8
    flat = np.arange(p.n_points)
    refs = p.ref_index(flat)
    idx = np.unravel_index(flat, p.shape)
    same_ref = refs == refs[0]
    assert np.all(idx[3][same_ref] == idx[3][0]) and np.all(idx[4][same_ref] == idx[4][0])
    assert len(np.unique(idx[0][same_ref])) == 3  # every k shares the reference


def test_scenarios_carry_the_axis_values_and_batch_only_what_varies():
    p = make(BASE)
    flat = np.arange(p.n_points)
    sc, axes = p.scenarios(flat, _FakePlant())
    idx = np.unravel_index(flat, p.shape)
    np.testing.assert_allclose(sc.field.k, np.array([0.0, 0.5, 1.0])[idx[0]])
    np.testing.assert_allclose(sc.field.eps, np.array([0.0, 1.0])[idx[1]])
    np.testing.assert_allclose(sc.field.C[:, 0, 3], np.array([1.0, 3.0])[idx[2]])
    np.testing.assert_allclose(sc.subject.height, np.array([1.6, 1.8])[idx[3]])
    assert axes.field.k == 0 and axes.subject.height == 0
    assert axes.subject.mass is None and axes.plant.cuff_stiffness is None
    assert sc.subject.mass.shape == ()
    # Noise seeds depend on the rep only: paired across every other axis.
    assert len(np.unique(sc.seed)) == 2
    np.testing.assert_array_equal(sc.seed, p.seeds[idx[-1]])
    # A chunk of references and points: the reference rows at k = 0, the batching of
    # every leaf as the points' (k always batched), so one program runs both.
    refs = p.ref_representative(np.arange(3))
    flat = np.concatenate([refs, [5, 6]])
    mixed, mixed_axes = p.scenarios(flat, _FakePlant(), np.arange(5) < 3)
    np.testing.assert_array_equal(mixed.field.k[:3], 0.0)
    np.testing.assert_array_equal(mixed.field.k[3:], sc.field.k[[5, 6]])
    assert mixed_axes.field.k == 0
    assert mixed_axes._replace(field=None) == axes._replace(field=None)
    assert mixed_axes.field._replace(k=None) == axes.field._replace(k=None)


def test_random_axes_are_reproducible_from_the_run_seed():
    text = "[run]\nseed = 5\n[controller]\nk = { random = { n = 4, low = 0.1, high = 2.0 } }\n"
    a, b = make(text), make(text)
    other = make(text.replace("seed = 5", "seed = 6"))
    ka, kb, kc = (np.array(x.axes[0].values["controller.k"]) for x in (a, b, other))
    np.testing.assert_array_equal(ka, kb)
    assert not np.allclose(ka, kc)
    assert np.all((ka >= 0.1) & (ka <= 2.0))


def test_logspace_zip_and_vector_axes():
    text = """
[controller]
k = { logspace = [-1, 1, 3] }
eps = [0.0, 0.5, 1.0]
[plant]
misalignment = [[0, 0, 0], [0, 0, 0.01]]
[[zip]]
keys = ["controller.k", "controller.eps"]
"""
    p = make(text)
    assert p.dims == ("k_eps", "misalignment", "target", "rep")
    assert p.shape == (3, 2, 1, 1)
    np.testing.assert_allclose(p.axes[0].values["controller.k"], [0.1, 1.0, 10.0])
    sc, axes = p.scenarios(np.arange(p.n_points), _FakePlant())
    np.testing.assert_allclose(sc.plant.misalignment[1], [0, 0, 0.01])
    assert axes.plant.misalignment == 0


def test_a_zip_group_may_name_its_dimension_and_its_settings():
    gains = "[controller]\nk = [0.0, 1.0]\neps = [0.0, 0.5]\n[[zip]]\n"
    keys = 'keys = ["controller.k", "controller.eps"]\n'
    assert make(gains + 'name = "gains"\n' + keys).dims == ("gains", "target", "rep")
    labelled = make(gains + 'name = "gains"\nlabels = ["off", "on"]\n' + keys)
    assert grid.coordinates(labelled)["gains_label"][1].tolist() == ["off", "on"]
    for labels in ('["off"]', '["a", "a"]', '["a", 2]'):
        with pytest.raises(ConfigError, match="labels"):
            make(gains + f"labels = {labels}\n" + keys)
    for bad in ('"rep"', '"movement_time"', '"two words"', "3"):
        with pytest.raises(ConfigError, match="zip\\[0\\].name"):
            make(gains + f"name = {bad}\n" + keys)


def test_familiarisation_of_a_single_reach_is_a_run_setting_a_protocol_has_its_own():
    assert sweep_file.loads("").run["familiarisation"] == 10
    assert sweep_file.loads("[run]\nfamiliarisation = 0\n").run["familiarisation"] == 0
    with pytest.raises(ConfigError, match="protocol.familiarisation"):
        sweep_file.loads("[run]\nfamiliarisation = 3\n[protocol]\ntrials = 2\n")
    with pytest.raises(ConfigError, match="run.familiarisation"):
        sweep_file.loads("[run]\nfamiliarisation = -1\n")


def test_preset_axis_varies_only_the_fields_that_differ():
    p = make('[subject]\npreset = ["healthy", "patient"]\nheight = 1.7\n')
    sc, axes = p.scenarios(np.arange(p.n_points), _FakePlant())
    assert axes.subject.synergy == 0 and axes.subject.height is None
    np.testing.assert_allclose(sc.subject.synergy[1], [1.0, 0.0, 0.0, -0.8])
    assert float(sc.subject.height) == 1.7


def test_targets_grid_sample_and_default():
    targets_grid = make("[targets]\ngrid = { x = [0.0, 0.1, 2], y = [0.1, 0.3, 3], z = -0.2 }\n")
    assert targets_grid.targets.shape == (6, 3) and np.all(targets_grid.targets[:, 2] == -0.2)
    sample = make("[targets]\nsample = { n = 5, low = [0, 0.1, -0.3], high = [0.2, 0.4, 0] }\n")
    assert sample.targets.shape == (5, 3)
    default = make("")
    np.testing.assert_allclose(default.targets, [[0.10, 0.30, -0.20]])


def test_unreachable_targets_are_dropped_and_reported():
    spec = sweep_file.loads("[targets]\npoints = [[0.1, 0.3, -0.2], [0.6, 0.6, 0.6]]\n")
    p = grid.make_plan(spec)  # the real check (MuJoCo C kinematics)
    assert p.targets.shape == (1, 3)
    assert len(p.dropped) == 1 and p.dropped[0][0] == [0.6, 0.6, 0.6]
    assert p.dropped[0][1]  # a reason is given


def test_the_physics_step_divides_the_control_period_and_defaults_to_it():
    """sim.dt is the physics step, sim.control_dt the robot's period; the rollout gets
    their ratio as substeps, and the plant is built at the control period."""
    from absynth.study.config.sweep_file import resolve, sim_config

    assert sim_config(resolve({})).substeps == 1
    spec = resolve({"sim": {"dt": 0.00025}})
    assert sim_config(spec).substeps == 4 and spec.sim["control_dt"] == 0.001
    spec = resolve({"sim": {"control_dt": 0.0005}})
    assert spec.sim["dt"] == 0.0005 and sim_config(spec).substeps == 1


def test_a_viscous_form_is_k_times_its_matrix_and_the_field_off_in_references(plant):
    """controller.K_form: each point's K is its k times the form of its C, k itself 0;
    the transparent rows have K = 0 too, and K is batched in every chunk."""
    from absynth.sim import controller

    spec = sweep_file.resolve(
        {"controller": {"law": "viscous", "K_form": "constraint", "k": [1.0, 2.0, 3.0],
                        "C": [[0.0, 1.0, 0.0, 3.0]]}}
    )  # fmt: skip
    plan = grid.make_plan(spec, check=lambda s, t: [""] * len(t))
    flat = np.arange(plan.n_points)
    off = np.zeros(plan.n_points, bool)
    off[-1] = True  # the last row is a transparent reference
    sc, axes = plan.scenarios(flat, plant, transparent=off)
    k = np.asarray(plan.axes[0].values["controller.k"])[np.unravel_index(flat, plan.shape)[0]]
    P = controller.projector(np.array([[0.0, 1.0, 0.0, 3.0]]))
    want = np.where(off[:, None, None], 0.0, k[:, None, None] * P)
    assert np.any(want)
    np.testing.assert_allclose(sc.field.K, want, atol=1e-12)
    assert not np.any(sc.field.k) and axes.field.K == 0


def test_the_viscous_and_elastic_laws_gains_are_checked_on_their_own_loops():
    """A diagonal form at k = 500 and K = 40 I are refused (the loop's bound ~24, and 1.2
    times 40 I), and kp = 5000; K = I passes; an elastic reach that cannot be made to its
    target has no reference and is refused."""
    for raw, message in (
        ({"law": "viscous", "K_form": "diagonal", "k": 500.0}, "controller.k = 500 N m s/rad"),
        ({"law": "viscous", "K": (40 * np.eye(4)).tolist()}, "controller.K = [[40.0"),
        ({"k": 300.0}, "controller.k = 300"),  # the default C is checked where none is given
        ({"law": "elastic", "kp": 5000.0}, "above what ABLE's elastic field can impose"),
    ):
        with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
            grid.make_plan(sweep_file.resolve({"controller": raw}))
    far = {"controller": {"law": "elastic", "kp": 10.0}, "targets": {"points": [[0.5, 0.5, 0.5]]}}
    with pytest.raises(ConfigError, match="no reference reach to target"):
        grid.make_plan(sweep_file.resolve(far))
    grid.make_plan(sweep_file.resolve({"controller": {"law": "viscous", "K": np.eye(4).tolist()}}))


def test_set_overrides_parse_as_toml():
    p = make(BASE, ["controller.k=[0.25, 2.0]", "subject.preset=patient", "run.repetitions=1"])
    assert p.axes[0].values["controller.k"] == [0.25, 2.0]
    assert p.spec.fixed["subject.preset"] == "patient"
    assert p.shape[-1] == 1


def test_effective_config_round_trips_through_toml():
    spec = sweep_file.loads(BASE, ["controller.alpha_max=5.0"])
    again = sweep_file.loads(tomlfile.dumps(spec.effective))
    assert again.effective == spec.effective
    assert again.config_hash() == spec.config_hash()
    assert sweep_file.loads(BASE).config_hash() != spec.config_hash()


def test_chunking_pads_nothing_more_than_the_devices_need():
    p = make(BASE)
    size, chunks = grid.chunk_ranges(p.n_points, 10)
    assert size == 10 and chunks[0] == (0, 10) and chunks[-1] == (90, 96) and len(chunks) == 10
    assert grid.chunk_ranges(p.n_points, 10, 2)[0] == 20  # 10 per device
    assert grid.chunk_ranges(3, 10, 2)[0] == 6  # each device the 3-lane program of one device


def test_small_passes_share_a_few_compiled_shapes():
    sizes = [grid.bucket(n) for n in range(1, 1025)]
    assert all(n <= b <= 1.5 * n for n, b in zip(range(1, 1025), sizes))
    assert len(set(sizes)) == 20  # 1, 2, 3, 4, 6, 8, ..., 768, 1024
    # quickstart-sized sweeps with 4 or 5 gains pad to one program
    assert grid.chunk_ranges(102, 256)[0] == grid.chunk_ranges(126, 256)[0] == 128


@pytest.mark.parametrize(
    "text, message",
    [
        ("[controler]\nk = 1\n", "controler: unknown section (did you mean controller?)"),
        ("[controller]\nkk = 1\n", "controller.kk: unknown key (did you mean controller.k?)"),
        ("[controller]\neps = 1.5\n", "controller.eps = 1.5: must be a number in [0, 1]"),
        ("[controller]\nk = -1\n", "controller.k = -1: must be a number in [0, 1000]"),
        ('[controller]\nk = "fast"\n', "controller.k = 'fast': must be a number"),
        ("[controller]\nk = [0.5, -1]\n", "controller.k = -1: must be a number in [0, 1000]"),
        ("[controller]\nC = [[0, 1, 0]]\n", "C is a list of rows of 4 numbers"),
        ("[controller]\nC = [[0, 1, 0, 3], [0, 2, 0, 6]]\n", "C must have full row rank"),
        (
            "[controller]\nC = [[[0, 1, 0, 3]], [[1, 0, 0, 0], [0, 1, 0, 0]]]\n",
            "controller.C axis: matrices have [1, 2] rows",
        ),
        ("[plant]\nmisalignment = [0, 0]\n", "plant.misalignment = [0, 0]: must be 3 numbers"),
        ("[plant]\ncuff_stiffness = 0\n", "plant.cuff_stiffness = 0: must be a number in (0"),
        ('[subject]\npreset = "athlete"\n', "subject.preset = 'athlete': must be one of"),
        ("[subject]\nfeedback_delay = 0.2\n", "exceeds sim.max_delay = 0.1 s"),
        ("[sim]\nmax_delay = 0.0\n", "(the subject's reflex delay): exceeds sim.max_delay = 0 s"),
        ("[subject]\nsynergy = [0, 0, 0, 0]\n", "the synergy row must not be zero"),
        ("[controller]\nk = { linspace = [0, 1] }\n", "linspace takes [start, stop, count]"),
        ("[controller]\nk = { range = [0, 1, 2] }\n", "an axis table is one of"),
        ("[controller]\nk = { random = { n = 3, low = 2, high = 1 } }\n", "with low <= high"),
        (
            '[controller]\nk = [0, 1]\neps = [0, 0.5, 1]\n[[zip]]\nkeys = ["controller.k", '
            '"controller.eps"]\n',
            "keys must have equal lengths: controller.k (2 values), controller.eps (3 values)",
        ),
        (
            '[controller]\nk = [0, 1]\n[[zip]]\nkeys = ["controller.k", "controller.eps"]\n',
            "controller.eps is not an axis of this sweep",
        ),
        ("[sim]\nduration = 0.555\n", "sim.duration = 0.555: must be a whole number of 100 Hz"),
        ("[sim]\ndt = [0.001, 0.002]\n", "sim.dt = [0.001, 0.002]: cannot be an axis"),
        ('[controller]\nlaw = "elastic"\n', 'controller.law = "elastic": give controller.kp'),
        ('[controller]\nlaw = "rigid"\n', "controller.law = 'rigid': must be one of"),
        (
            '[controller]\nlaw = "viscous"\nK_form = "diagonal"\nk = 1.0\n[protocol]\n'
            '[[protocol.blocks]]\nname = "off"\nk = 0.0\n',
            "protocol.blocks[0].k: a block's own field is the constraint law's",
        ),
        ("[controller]\nkp = 10.0\n", "controller.kp: only the elastic law has a reference"),
        (
            '[controller]\nlaw = "elastic"\nkp = 10.0\nk = 1.0\n',
            "controller.k: the elastic law has no constraint gain",
        ),

        ('[controller]\nlaw = ["viscous", "constraint"]\n', "controller.law: one per sweep"),
        ('[controller]\nlaw = "viscous"\n', 'controller.law = "viscous": give controller.K'),
        ("[controller]\nK = [[1, 0], [0, 1]]\n", "controller.K = [[1, 0], [0, 1]]: must be a 4"),
        ('[controller]\nK_form = "diagonal"\n', "controller.K_form: only the viscous law"),
        (
            '[controller]\nlaw = "viscous"\nK_form = "curl q2-q2"\n',
            "controller.K_form = 'curl q2-q2': \"constraint\", \"diagonal\" or \"curl qI-qJ\"",
        ),
        (
            '[controller]\nlaw = "viscous"\nK_form = "diagonal"\neps = 0.5\n',
            "controller.eps: the viscous law has no non-dissipative share",
        ),
        (
            '[controller]\nlaw = "viscous"\nK_form = "diagonal"\n'
            '[tune]\nfree = ["controller.eps"]\n',
            "tune.free: controller.eps is not a parameter of the viscous law with K_form",
        ),
        ("[sim]\ndt = 0.0003\n", "sim.dt = 0.0003 s: the physics step must divide the control"),
        ("[sim]\ndt = 0.002\n", "sim.dt = 0.002 s: the physics step must divide the control"),
        ("[sim]\ncontrol_dt = 0.0013\n", "sim.duration = 2: must be a whole number of 100 Hz"),
        ('[run]\nname = "a b"\n', "run.name = 'a b': use letters, digits"),
        ("[run]\nrepetitions = 0\n", "run.repetitions = 0: must be an integer in [1"),
        ("[targets]\npoints = [[0.1, 0.2]]\n", "targets.points = [[0.1, 0.2]]: a list of"),
        ("[targets]\npoints = [[1, 2, 3]]\n", "offsets are in metres"),
        ("[targets]\ngrid = { x = 0 }\n", "targets.grid = {'x': 0}: needs x, y, z"),
        ("[traces]\nlimit = 0\n", "traces.limit = 0: a positive integer"),
        (
            "[protocol]\ntrails = 3\n",
            "protocol.trails: unknown key (did you mean protocol.trials?)",
        ),
        ("[protocol]\ntrials = 0\n", "protocol.trials = 0: a whole number of recorded trials"),
        ("[protocol]\nfamiliarisation = -1\n", "protocol.familiarisation = -1: a whole number"),
        (
            "[protocol]\n[[protocol.blocks]]\nk = 1.0\n",
            "protocol.blocks[0].C: required where k > 0",
        ),
        (
            "[protocol]\n[[protocol.blocks]]\nk = 1.0\nC = [[0, 1, 0, 3], [1, 0, 0, 0]]\n",
            "protocol.blocks[0].C = [[0, 1, 0, 3], [1, 0, 0, 0]]: a 1 x 4 matrix",
        ),
        ("[protocol]\n[[protocol.blocks]]\neps = 0.5\n", "a block sets its own field with k"),
        (
            '[protocol]\n[[protocol.blocks]]\nname = "a"\n[[protocol.blocks]]\nname = "a"\n',
            "protocol.blocks[1].name = 'a': a name no other block has",
        ),
        (
            "[protocol]\n[traces]\nmatch = { rep = 0 }\n",
            "[traces] with [protocol]: traces are recorded for single-reach sweeps only",
        ),
        ("[run\n", "not valid TOML"),
    ],
)
def test_bad_input_names_the_key_the_value_and_what_is_allowed(text, message):
    with pytest.raises(ConfigError) as e:
        sweep_file.loads(text)
    assert message in str(e.value)


@pytest.mark.parametrize(
    "override, message",
    [
        ("controller.k", "expected key=value"),
        ("k=1", "key must be section.name"),
        ("controller.k=[0.5, -2]", "controller.k = -2"),
    ],
)
def test_bad_overrides_are_refused(override, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        sweep_file.loads("", [override])


class _FakePlant:
    """Just the defaults ``Plan.scenarios`` reads (no MuJoCo, no JAX)."""

    def __init__(self):
        from absynth.sim.plant import PlantParams

        self.defaults = PlantParams(*([np.zeros(4)] * len(PlantParams._fields)))


def test_a_synergy_infeasible_from_the_start_posture_is_refused():
    # q1-q2: the arm's redundant direction at the start barely moves it (|c . n| = 0.06).
    spec = sweep_file.loads("[subject]\nsynergy = [1, -1, 0, 0]\n")
    with pytest.raises(ConfigError, match=r"subject.synergy = \[1.0, -1.0, 0.0, 0.0\]: infeasible"):
        grid.make_plan(spec)
    assert grid.make_plan(sweep_file.loads("[subject]\nsynergy = [0, 0.5, 0, 1]\n")).n_points == 1


def test_every_shipped_sweep_file_is_valid():
    from pathlib import Path

    files = sorted((Path(__file__).parents[2] / "sweeps").glob("*.toml"))
    assert len(files) >= 5
    for path in files:
        sweep_file.load(path)  # raises ConfigError naming the key


@pytest.mark.parametrize("zipped", [False, True], ids=["alone", "zipped"])
def test_an_axis_named_like_a_metric_keeps_its_coordinate_in_the_dataset(zipped):
    """subject.movement_time is a metric's name too: the axis must not lose its values."""
    from absynth.sim import metrics
    from absynth.store import datasets

    swept = "movement_time = [0.9, 1.1]" + ("\nmass = [70.0, 80.0]" if zipped else "")
    text = BASE.replace("height = [1.6, 1.8]", swept)
    if zipped:
        text += "[[zip]]\nkeys = ['subject.movement_time', 'subject.mass']\n"
    p = make(text)
    data = {m: np.zeros(p.shape) for m in metrics.METRIC_NAMES}
    ds = datasets.metrics_dataset(p.dims, grid.coordinates(p), data, np.zeros(p.shape, bool), {})
    assert "movement_time" not in p.dims
    assert ds["movement_time"].attrs["units"] == "s"  # the metric, over every dimension
    assert ds["movement_time"].dims == p.dims
    np.testing.assert_allclose(ds["subject_movement_time"].values, [0.9, 1.1])

"""The physics and the closed loop, pure JAX: ABLE, a reaching subject, the constraint field.

Knows nothing of configs, files or the command line. One module per stage
(controller, exo_loop, anthropometry, plant, subject, rollout, metrics) and one
batch engine (``batch``) that every command's batches go through. The public
API, flat (the rollout itself is ``absynth.sim.rollout.rollout``: its module's
name is taken):
"""

from absynth.sim.batch import PROGRAMS, Engine, vmapped
from absynth.sim.controller import (
    ALPHA_MAX,
    FieldParams,
    field_power,
    field_torque,
    nonlinear_field_torque,
    projector,
)
from absynth.sim.metrics import (
    METRIC_NAMES,
    METRICS,
    constraint_residual_of,
    normalized_covariance,
    reach_metrics,
    velocity_covariance,
)
from absynth.sim.plant import Plant, PlantParams, build_plant
from absynth.sim.rollout import make_scenario
from absynth.sim.subject import PRESETS, SubjectParams
from absynth.sim.types import FIELD_DEFAULTS, Outcome, ReachSums, Scenario, SimConfig, Trace

__all__ = [
    "ALPHA_MAX",
    "FIELD_DEFAULTS",
    "METRICS",
    "METRIC_NAMES",
    "PRESETS",
    "PROGRAMS",
    "Engine",
    "FieldParams",
    "Outcome",
    "Plant",
    "PlantParams",
    "ReachSums",
    "Scenario",
    "SimConfig",
    "SubjectParams",
    "Trace",
    "build_plant",
    "constraint_residual_of",
    "field_power",
    "field_torque",
    "make_scenario",
    "nonlinear_field_torque",
    "normalized_covariance",
    "projector",
    "reach_metrics",
    "velocity_covariance",
    "vmapped",
]

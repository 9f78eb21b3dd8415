"""Every default of every parameter lies in its stated range, in its stated shape."""

import dataclasses

import numpy as np
import pytest

from absynth.sim import controller, subject
from absynth.sim import plant as plant_lib
from absynth.sim.types import SIM_INFO, SimConfig

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second


def _check(values, table, owner):
    for name, info in table.items():
        v = np.asarray(getattr(values, name) if not isinstance(values, dict) else values[name])
        if info.shape == "matrix":
            assert v.ndim == 2 and v.shape[1] == 4, (owner, name)
            continue
        shape = (4, 4) if info.shape == "square" else tuple(info.shape)
        assert v.shape == shape, (owner, name, v.shape)
        low_ok = np.all(v > info.low) if info.open_low else np.all(v >= info.low)
        assert low_ok and np.all(v <= info.high), (owner, name, v, info)


def test_subject_presets_lie_in_their_ranges():
    for name, preset in subject.PRESETS.items():
        _check(preset(), subject.SUBJECT_INFO, name)


def test_plant_and_controller_defaults_lie_in_their_ranges(plant):
    _check(plant.defaults, plant_lib.PLANT_INFO, "plant")
    _check(controller.FIELD_DEFAULTS, controller.FIELD_INFO, "controller")


def test_sim_defaults_lie_in_their_ranges():
    defaults = {f.name: f.default for f in dataclasses.fields(SimConfig)}
    _check(defaults, SIM_INFO, "sim")

"""The closed loop in MuJoCo C + numpy (the benchmark's baseline) against the JAX rollout.

Two implementations of the whole loop, sharing only the MJCF: MJX and absynth's
JAX code on one side, ``mujoco.batch`` and a numpy port on the other. In
float64 and without noise they must give the same reach.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import mujoco_c_baseline  # noqa: E402

# Same arithmetic in another order, 500 closed-loop steps, float64.
AGREEMENT_ATOL = 1e-9  # m


def test_mujoco_c_and_numpy_loop_agrees_with_the_jax_rollout():
    assert mujoco_c_baseline.agreement(duration=0.5) < AGREEMENT_ATOL

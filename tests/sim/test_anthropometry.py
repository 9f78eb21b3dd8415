"""de Leva's (1996) segment tables, scaled by height and mass."""

import numpy as np
import pytest

from absynth.sim import anthropometry

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second


def test_de_leva_scaling():
    male = anthropometry.segments(1.75, 70.0, 0.0, xp=np)
    np.testing.assert_allclose(male.mass, [0.0271 * 70, 0.0162 * 70, 0.0061 * 70])
    np.testing.assert_allclose(male.length[:2], [0.1618 * 1.75, 0.1545 * 1.75])
    np.testing.assert_allclose(male.com[0] / male.length[0], 0.5772)
    half = anthropometry.segments(1.75, 70.0, 0.5, xp=np)
    female = anthropometry.segments(1.75, 70.0, 1.0, xp=np)
    np.testing.assert_allclose(half.mass, 0.5 * (male.mass + female.mass))


def test_segments_scale_as_mass_and_length_say():
    a = anthropometry.segments(1.60, 60.0, 0.0, xp=np)
    b = anthropometry.segments(1.92, 90.0, 0.0, xp=np)
    np.testing.assert_allclose(b.mass / a.mass, 1.5, rtol=1e-6)
    np.testing.assert_allclose(b.length / a.length, 1.2, rtol=1e-6)
    # Moments of inertia scale as mass x length^2.
    np.testing.assert_allclose(b.inertia / a.inertia, 1.5 * 1.2**2, rtol=1e-5)

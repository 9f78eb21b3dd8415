"""Shared test set-up: strict JAX, a persistent compile cache, one plant per session."""

import os
from pathlib import Path

import pytest

CACHE = Path(
    os.environ.setdefault("ABSYNTH_JAX_CACHE", str(Path(__file__).parent.parent / ".jax_cache"))
)

from absynth import runtime  # noqa: E402

runtime.enable_compilation_cache(CACHE)


@pytest.fixture(scope="session")
def plant():
    from absynth.plant import build_plant

    return build_plant()

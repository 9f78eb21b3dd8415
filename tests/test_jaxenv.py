"""Where a protocol's lanes run (``jaxenv.protocol_devices``)."""

import jax
import pytest

from absynth import jaxenv

pytestmark = pytest.mark.quick


class _Gpu:
    platform = "gpu"


def test_a_few_lanes_run_on_the_host_where_there_is_an_accelerator(monkeypatch):
    cpu = jax.devices("cpu")
    gpus = [_Gpu(), _Gpu()]
    monkeypatch.setattr(jaxenv.jax, "devices", lambda backend=None: cpu if backend else gpus)
    assert jaxenv.protocol_devices(1) == cpu[:1]  # auto: one lane is launch-bound on a GPU
    assert jaxenv.protocol_devices(jaxenv.HOST_LANES) == cpu[:1]
    assert jaxenv.protocol_devices(jaxenv.HOST_LANES + 1) == gpus  # every GPU, as before
    assert jaxenv.protocol_devices(1, "accelerator") == gpus
    assert jaxenv.protocol_devices(10**5, "host") == cpu[:1]


def test_on_a_cpu_every_placement_is_the_cpu_and_a_bad_one_is_named():
    if jax.devices()[0].platform != "cpu":
        pytest.skip("a machine with an accelerator")
    for placement in jaxenv.PLACEMENTS:
        assert jaxenv.protocol_devices(3, placement) == jax.devices()
    with pytest.raises(ValueError, match="placement 'gpu': one of auto, host, accelerator"):
        jaxenv.protocol_devices(1, "gpu")

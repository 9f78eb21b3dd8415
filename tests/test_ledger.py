"""The compile ledger (tests/programs.py) counts what it says it counts."""

import logging

import jax
import jax.numpy as jnp
import programs
import pytest

from absynth import jaxenv

pytestmark = pytest.mark.quick


def _record(test, key, seconds, hit=False, process="gw0"):
    return dict(test=test, name=f"jit({key})", key=key, seconds=seconds, hit=hit, process=process)


def test_costly_programs_are_the_slow_compiles_and_the_cache_hits_counted_once():
    records = [
        _record("a", "rollout", 20.0),
        _record("b", "rollout", 0.3, hit=True, process="gw1"),  # the same program, cached
        _record("b", "grad", 60.0),
        _record("c", "small", 0.3),  # cheap: not costly
        _record("c", "small", 0.3),  # ... and compiled again in one process
        _record("c", "tiny", 0.1),
        _record("c", "tiny", 0.1),  # a repeat too cheap to report
        _record("d", "kept", 0.1, hit=True),  # the cache keeps only >= 1 s programs
    ]
    costly, per_test, repeated, _ = programs._summary(records)
    assert set(costly) == {"rollout", "grad", "kept"}
    assert per_test["b"] == pytest.approx(60.3) and per_test["c"] == pytest.approx(0.8)
    assert repeated == {"small": 1}
    assert programs.read_budget() >= 1  # tests/programs.txt holds a number


def test_two_programs_of_one_name_and_shapes_are_told_apart_by_the_cache_key():
    """Two rollouts under one name and argument shapes (two lambdas, or a value baked in)
    are two programs: the ledger counts them by the persistent cache's key where it has
    one, and by name and shapes only where the cache is off."""
    a = _record("a", "lambda", 12.0) | {"program": "jit_lambda-1111"}
    b = _record("b", "lambda", 14.0) | {"program": "jit_lambda-2222"}
    cached_a = _record("c", "lambda", 0.2, hit=True) | {"program": "jit_lambda-1111"}
    costly, _, _, _ = programs._summary([a, b, cached_a])
    assert len(costly) == 2
    costly, _, _, _ = programs._summary(
        [_record("a", "lambda", 12.0), _record("b", "lambda", 14.0)]
    )
    assert len(costly) == 1  # without keys: merged, as before


def test_the_ledger_reads_the_cache_key_from_jaxs_log():
    handler = programs._CacheKey()
    for message in (
        "PERSISTENT COMPILATION CACHE MISS for 'jit_f' with key 'jit_f-abc123'",
        "Persistent compilation cache hit for 'jit_f' with key 'jit_f-abc123'",
    ):
        programs._now["cache_key"] = None
        handler.emit(logging.makeLogRecord({"msg": message, "levelno": logging.DEBUG}))
        assert programs._now["cache_key"] == "jit_f-abc123"
    programs._now["cache_key"] = None


def test_a_compile_here_is_recorded_with_its_cache_key():
    """JAX's own log line, as this JAX writes it (a JAX that words it otherwise would
    make the ledger fall back to names and shapes without saying so)."""
    if jaxenv.default_cache_dir() == jaxenv.CACHE_OFF:
        pytest.skip("the persistent cache is off: no key to read")
    jax.jit(lambda x: x * 3.0 + 0.25)(jnp.ones(5))
    record = programs._records[-1]
    assert record["program"].startswith("jit_") and record["program"] != record["key"]

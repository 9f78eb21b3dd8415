"""The compile ledger (tests/programs.py) counts what it says it counts."""

import programs
import pytest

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

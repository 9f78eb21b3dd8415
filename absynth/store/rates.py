"""Measured step rates, per device kind and code, for the dry run's time estimate.

Every sweep that finishes records what it measured on its devices (physics steps per second at
its batch, its compile seconds), and so does ``absynth bench``, in one small JSON file
of the user's (``$ABSYNTH_RATES``, else ``~/.cache/absynth/rates.json``), keyed by the
device kind and the code's fingerprint (``rundir.code_fingerprint``): an estimate comes
only from the current code on the same kind of device, never from a source checkout's
old benchmark files, and says so where there is none.
"""

import json
import os
import time
from pathlib import Path

from absynth.store import rundir

KEEP = 8  # measurements kept per device kind and code (the newest)


def path() -> Path:
    given = os.environ.get("ABSYNTH_RATES")
    return Path(given) if given else Path.home() / ".cache" / "absynth" / "rates.json"


def _read() -> dict:
    try:
        data = json.loads(path().read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def key(device_kind: str) -> str:
    return f"{device_kind} | {rundir.code_fingerprint()}"


def record(device_kind: str, batch: int, steps_per_s: float, compile_s: float, source: str):
    """Add one measurement for this device kind and the current code (best effort: a rate
    that cannot be written is not worth failing a run for)."""
    data = _read()
    rows = data.get(key(device_kind), [])
    rows.append(
        {
            "batch": int(batch),
            "steps_per_s": float(steps_per_s),
            "compile_s": float(compile_s),
            "source": source,
            "date": time.strftime("%Y-%m-%d"),
        }
    )
    data[key(device_kind)] = rows[-KEEP:]
    try:
        rundir.atomic_write_json(path(), data)
    except OSError:
        pass


def measured(device_kind: str) -> list:
    """This device kind's measurements with the current code, oldest first."""
    return _read().get(key(device_kind), [])

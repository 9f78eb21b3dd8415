"""Ctrl-C at any moment: one line and exit 130, never lost, never after the run is done.

Python turns SIGINT into a ``KeyboardInterrupt`` wherever the interpreter happens to
be, and some places swallow it: an exception in a garbage-collection callback (JAX
registers one that frees XLA's buffers) or a finaliser is printed as "Exception
ignored" and the run goes on. So the CLI installs ``on_sigint``, which

* before the command runs (imports, parsing: nothing written yet) ends the process
  at once with one line and status 130;
* while it runs, records the interrupt and raises it, except inside a
  garbage-collection callback, where it would be swallowed: there it only records
  it, and the next ``check`` (each batch fetched from the device, each progress
  update) raises it;
* once the command has finished (``finished``), changes nothing: its results are
  written and it exits 0.
"""

import gc
import os
import signal
import sys

_STATE = {"phase": "starting", "pending": False}


def install():
    """Take SIGINT for absynth's CLI (the main thread only: a library user keeps theirs)."""
    try:
        signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread
        pass


def running():
    """The command has started: an interrupt now stops it where it is."""
    _STATE.update(phase="running", pending=False)


def finished():
    """The command is done: a later Ctrl-C changes nothing."""
    _STATE["phase"] = "finished"


def pending() -> bool:
    return _STATE["pending"]


def check():
    """Raise the interrupt that a callback swallowed (a safe point of a long loop)."""
    if _STATE["pending"] and _STATE["phase"] == "running":
        raise KeyboardInterrupt


def _in_gc_callback(frame) -> bool:
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in codes:
            return True
        frame = frame.f_back
    return False


def on_sigint(signum, frame):
    phase = _STATE["phase"]
    if phase == "finished":
        return
    if phase == "starting":  # nothing is written yet: leave at once, one line
        sys.stderr.write("\nabsynth: interrupted\n")
        sys.stderr.flush()
        os._exit(130)
    _STATE["pending"] = True
    if not _in_gc_callback(frame):
        raise KeyboardInterrupt

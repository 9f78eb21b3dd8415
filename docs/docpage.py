"""What every page of docs/ shares: its script writes it, on the current model, and
says when, on which machine and at which commit.

    python docs/X.py        # writes docs/X.md

Earlier versions of a page (earlier models) are in git's history, not on the page.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

import absynth
from absynth.store import rundir

DOCS = Path(__file__).resolve().parent


def provenance(script: str, seconds: float) -> str:
    """The line under a page's title: how, when and where its numbers were made."""
    commit = (rundir.git_commit()["commit"] or "unknown")[:7]
    changed = subprocess.run(  # the pages and figures docs/ writes do not count
        ["git", "status", "--porcelain", "--", ".", ":!docs/*.md", ":!docs/*.png"],
        cwd=absynth.CHECKOUT,
        capture_output=True,
        text=True,
    ).stdout.strip()
    commit += " with uncommitted changes" if changed else ""
    device = jax.devices()[0]
    where = (
        f"the CPU ({os.cpu_count()} cores)"
        if device.platform == "cpu"
        else f"{device.device_kind} x{len(jax.devices())}"
    )
    return (
        f"Written by `python docs/{script}` on {time.strftime('%Y-%m-%d')}, commit {commit}, "
        f"on {where}, in {seconds:.0f} s: every number below is from that run of the "
        "current model."
    )


def write(script: str, title: str, body: list, t0: float) -> Path:
    """docs/<script>.md: the title, the provenance line, the body's lines."""
    out = DOCS / Path(script).with_suffix(".md").name
    text = [f"# {title}", "", provenance(script, time.perf_counter() - t0), ""] + body
    out.write_text("\n".join(text).rstrip() + "\n")
    print(out)
    return out


def absynth_command(*args) -> None:
    """Run ``absynth ARGS...`` as a child process (its own JAX), from the checkout; a
    failure stops the page."""
    command = [sys.executable, "-m", "absynth", *map(str, args)]
    subprocess.run(command, check=True, cwd=absynth.CHECKOUT)


def sweep(config: Path, out: Path, *overrides: str) -> Path:
    """Run ``absynth sweep CONFIG --out OUT`` and return OUT."""
    absynth_command("sweep", config, "--out", out, *(x for o in overrides for x in ("--set", o)))
    return out


def scratch() -> tempfile.TemporaryDirectory:
    """A folder for the runs a page is made from (deleted after)."""
    return tempfile.TemporaryDirectory(prefix="absynth-docs-")

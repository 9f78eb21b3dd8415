"""Run directories: manifest, config, chunk files, merged datasets.

Every file is written atomically (a temporary file in the same folder, then
``os.replace``), so a run killed at any instant leaves either a whole chunk or
none, and a resumed run picks up from the chunks that exist.

    DIR/manifest.json     versions, commit, devices, seed, config hash, timings, status
    DIR/config.toml       the effective config (file + --set), what --resume reads
    DIR/plan.json         the expanded axes, targets (and the dropped ones), chunks
    DIR/chunks/chunk-NNNNN.npz  each finished chunk: its references' hand paths,
                          its points' metrics (and their traces, where asked)
    DIR/metrics.nc        the merged dataset (xarray, netCDF)
    DIR/traces.nc         100 Hz traces of the points [traces] asks for
    DIR/.lock             held (flock) by the process writing the run

A chunk is trusted only after a verified load (``load_chunk``): every array
present, read whole (the zip's CRC-32 checked), of the chunk's length. A file
that fails is recomputed, never merged.
"""

import contextlib
import fcntl
import functools
import hashlib
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

import absynth
from absynth.store import tomlfile


def atomic_write_bytes(path: Path, data: bytes):
    """Write ``path`` whole or not at all (a temporary file beside it, then a rename). An
    OS error (a full disk, say) names ``path``, never the temporary file."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are meant to be shared
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise OSError(e.errno, e.strerror, str(path)) from None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str):
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj):
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def atomic_write_npz(path: Path, arrays: dict):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def chunk_path(run_dir: Path, i: int) -> Path:
    return run_dir / "chunks" / f"chunk-{i:05d}.npz"


def load_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# What each chunk file records of whose it is: its place, the run's config, and the code
# that wrote it (``code_fingerprint``).
IDENTITY = ("chunk_index", "config_hash", "code")


def load_chunk(path: Path, expected: dict, identity=None, stream=None) -> dict | None:
    """A chunk file's arrays if it is whole, as expected and this run's, else None
    (recompute it).

    Args:
      path: the chunk file.
      expected: ``{name: rows}``: the arrays it must hold and the leading length of each.
      identity: what the file must record of ``IDENTITY`` (a chunk swapped by hand, copied
        from another run of the same layout or written by other code is not used); a
        tuple value: any of them.
      stream: where to say why a file is not used (default: stderr).
    """
    if not path.is_file():
        return None
    try:
        arrays = load_npz(path)  # reads every member: a bad CRC-32 raises here
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        why = f"unreadable ({type(e).__name__}: {e})"
    else:
        recorded = {k: arrays.pop(k).item() for k in IDENTITY if k in arrays}
        missing = set(expected) - set(arrays)
        short = [k for k, n in expected.items() if k in arrays and len(arrays[k]) != n]
        foreign = identity is not None and not all(
            (recorded.get(k) in v) if isinstance(v, tuple) else recorded.get(k) == v
            for k, v in identity.items()
        )
        if not missing and not short and not foreign:
            return arrays
        if foreign:
            names = {"chunk_index": "chunk", "config_hash": "config hash", "code": "code"}
            off = [
                k for k, v in identity.items()
                if not ((recorded.get(k) in v) if isinstance(v, tuple) else recorded.get(k) == v)
            ]  # fmt: skip
            theirs = ", ".join(f"{names.get(k, k)} {recorded.get(k, '(none)')}" for k in off)
            ours = ", ".join(
                f"{names.get(k, k)} "
                + (" or ".join(map(str, identity[k])) if isinstance(identity[k], tuple)
                   else str(identity[k]))
                for k in off
            )  # fmt: skip
            why = f"records {theirs}, not this run's {ours}"
        else:
            why = f"missing {sorted(missing)}" if missing else f"{short[0]} has the wrong length"
    print(f"{path}: {why}; recomputing it", file=stream or sys.stderr)
    return None


class RunLocked(RuntimeError):
    """Another process holds the run directory."""


@contextlib.contextmanager
def lock(run_dir: Path):
    """Hold ``DIR/.lock`` while writing the run; a second writer gets ``RunLocked``.

    An advisory ``flock``: the kernel releases it when the holder exits, even by
    kill -9, so a killed run never leaves a stale lock behind.
    """
    path = run_dir / ".lock"
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RunLocked(
                f"{run_dir}: {holder} is writing this run directory; wait for it to "
                "finish (or stop it) before resuming"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"process {os.getpid()} on {platform.node()}")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def versions() -> dict:
    import jax
    import mujoco

    out = {
        "absynth": absynth.__version__,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    try:
        from importlib.metadata import version

        out["mujoco_mjx"] = version("mujoco-mjx")
    except Exception:  # noqa: BLE001 - a source checkout without metadata
        out["mujoco_mjx"] = "unknown"
    return out


def git_commit() -> dict:
    root = absynth.CHECKOUT
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                timeout=10,
            ).stdout.strip()
            != ""
        )
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit or None, "dirty": dirty if commit else None}


@functools.cache
def code_fingerprint() -> str:
    """What code a result comes from: the package version and a hash of absynth's own
    sources and shipped models (every default lives in them), ``"0.1.0+3f2a7b..."``.
    Two runs of one config by different code are two models: chunks, practice states
    and resumes check it."""
    from importlib import resources

    package = Path(absynth.__file__).resolve().parent
    try:
        models = Path(str(resources.files("absynth.models")))
    except ModuleNotFoundError:  # a source checkout on the path, not installed
        models = absynth.CHECKOUT / "models"
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")) + sorted(models.glob("*.xml")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return f"{absynth.__version__}+{digest.hexdigest()[:16]}"


def new_manifest(kind: str, name: str, seed: int, config_hash: str, devices=None) -> dict:
    """A run's manifest as it starts: what ran, from which config, on which devices."""
    import jax

    devices = devices if devices is not None else jax.devices()
    return {
        "kind": kind,
        "name": name,
        "command": command_line(),
        "status": "running",
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": versions(),
        "git": git_commit(),
        "code": code_fingerprint(),
        "devices": device_names(devices),
        "seed": seed,
        "config_hash": config_hash,
        "timings": {},
    }


def command_line() -> str:
    """The command this process runs, as typed (``absynth ...`` for the CLI)."""
    import shlex

    program = Path(sys.argv[0]).name
    head = ["absynth"] if program in ("absynth", "__main__.py") else [sys.argv[0]]
    return shlex.join(head + sys.argv[1:])


def start(
    run_dir: Path,
    kind: str,
    *,
    name: str,
    seed: int,
    config_hash: str,
    config: dict,
    devices=None,
    resumable: bool = False,
    resume: bool = False,
    hold: contextlib.ExitStack | None = None,
    **fields,
) -> dict:
    """Start a run directory, the one way every command does: refuse one that is not
    empty (nothing is overwritten; ``resumable``: the message offers ``--resume``),
    create it, take its lock into ``hold`` (an ``ExitStack`` the caller closes when
    the run ends), write ``config.toml`` (the effective ``config``) and
    ``manifest.json`` (``new_manifest`` and ``fields``). ``resume``: the run's own
    directory, which must hold a run (its config and manifest are written anew).

    Returns the manifest, for the command to complete and ``write_manifest`` again.
    """
    run_dir = Path(run_dir)
    prepare_run_dir(run_dir, resume=resume, resumable=resumable)
    if hold is not None:
        hold.enter_context(lock(run_dir))
    manifest = new_manifest(kind, name, seed, config_hash, devices) | fields
    atomic_write_text(run_dir / "config.toml", tomlfile.dumps(config))
    write_manifest(run_dir, manifest)
    track(run_dir, manifest)
    return manifest


_STARTED = []  # (run directory, its manifest) of every run this process started


def track(run_dir: Path, manifest: dict):
    """A run this process writes (``start``'s, or a resumed one's manifest): what
    ``marks_unfinished`` marks if it ends by an exception."""
    _STARTED.append((Path(run_dir), manifest))


@contextlib.contextmanager
def marks_unfinished():
    """A run started (or ``track``-ed) inside that ends by an exception leaves its
    manifest "interrupted" (Ctrl-C) or "failed", with the error, not "running" (so
    ``report`` says so)."""
    before = len(_STARTED)
    try:
        yield
    except BaseException as e:
        for run_dir, manifest in _STARTED[before:]:
            if manifest.get("status") == "running":
                manifest["status"] = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
                manifest["error"] = repr(e)[:500]
                with contextlib.suppress(OSError):  # a full disk: the error says it already
                    write_manifest(run_dir, manifest)
        raise


# The results a report draws: the manifest records each one's sha256 as it stands when
# the manifest is written, and ``verify`` checks them before they are read again.
CHECKSUMMED = (
    "metrics.nc", "traces.nc", "learning.nc", "identification.json", "models.nc",
    "sensitivity.nc", "sobol.nc", "morris.nc",
)  # fmt: skip


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(run_dir: Path, manifest: dict):
    run_dir = Path(run_dir)
    sums = {n: sha256_of(run_dir / n) for n in CHECKSUMMED if (run_dir / n).is_file()}
    if sums:
        manifest["checksums"] = sums
    atomic_write_json(run_dir / "manifest.json", manifest)


def verify(run_dir: Path, manifest: dict) -> list:
    """The results that differ from what the run wrote (their sha256 against the
    manifest's): one line each, naming the file; [] where all agree or none is
    recorded."""
    bad = []
    for name, digest in (manifest.get("checksums") or {}).items():
        path = Path(run_dir) / name
        if path.is_file() and sha256_of(path) != digest:
            bad.append(f"{path}: changed since the run wrote it (its sha256 is not the "
                       "manifest's)")  # fmt: skip
    return bad


def read_manifest(run_dir: Path) -> dict:
    """A run's manifest; a missing or unreadable one is a ``ValueError`` naming it."""
    path = Path(run_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: missing; not a run directory absynth wrote") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg if hasattr(e, 'msg') else e})") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: not a manifest (a JSON object)")
    return manifest


def device_names(devices) -> list:
    return [f"{d.device_kind} ({d.platform}:{d.id})" for d in devices]


def check_run_dir(run_dir: Path, resume: bool, resumable: bool = True):
    """``prepare_run_dir``'s refusals, creating nothing (a command's first check).

    ``resumable``: whether the command has ``--resume`` (the message says how to go on).
    """
    if resume:
        if not (run_dir / "manifest.json").is_file():
            raise FileNotFoundError(f"{run_dir}: no run to resume (no manifest.json)")
        return
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        then = (
            f"or continue that run with --resume {run_dir}"
            if resumable
            else "or remove it to run again (this command does not resume)"
        )
        if not run_dir.is_dir():
            raise FileExistsError(
                f"{run_dir}: exists and is a file, not a folder; nothing is overwritten. "
                "Choose another --out"
            )
        raise FileExistsError(
            f"{run_dir}: exists and is not empty; nothing is overwritten. Choose another --out, "
            + then
        )
    for parent in run_dir.parents:  # the first existing parent must be a directory
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(20, "Not a directory", str(parent))
            break


def prepare_run_dir(run_dir: Path, resume: bool, resumable: bool = True):
    """Refuse to overwrite: a new run needs a missing or empty folder."""
    check_run_dir(run_dir, resume, resumable)
    if not resume:
        run_dir.mkdir(parents=True, exist_ok=True)

"""Sweep configuration: TOML in, a validated ``SweepSpec`` out.

Defaults live in code (the presets and ``PlantParams`` defaults); a file
overrides them; an unknown key, a wrong type or a value out of range is a
``ConfigError`` that names the key, the bad value and what is allowed, raised
before any work.

Sections: ``[run]``, ``[sim]``, ``[controller]``, ``[subject]``, ``[plant]``,
``[targets]``, ``[[zip]]``, ``[traces]``. Any numeric parameter of the
controller, subject or plant is either fixed or an axis:

    k = 1.0                                      # fixed
    k = [0.2, 0.4, 1.0]                          # an axis of three values
    k = { linspace = [0.0, 2.0, 5] }             # 5 values from 0 to 2
    k = { logspace = [-1, 1, 5] }                # 5 values from 0.1 to 10
    k = { random = { n = 8, low = 0.1, high = 2.0 } }   # drawn from run.seed

A vector parameter (``plant.misalignment``, ``subject.synergy``, ...) is fixed
as one vector and an axis as a list of vectors; ``controller.C`` is fixed as one
l x 4 matrix and an axis as a list of matrices. Axes combine as a full grid;
``[[zip]] keys = [...]`` makes axes of equal length vary together.
"""

import difflib
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from absynth.sim import subject as subj


class ConfigError(ValueError):
    """A bad sweep configuration; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class Param:
    """One configurable parameter."""

    shape: Any  # () | (n,) | "matrix" | "str" | "int" | "bool"
    low: float = -math.inf
    high: float = math.inf
    unit: str = "-"
    help: str = ""
    choices: tuple = ()
    open_low: bool = False  # low excluded
    sweepable: bool = True

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.shape == "bool":
            return "true or false"
        if self.shape == "str":
            return "a string"
        if self.shape == "matrix":
            return "an l x 4 matrix of full row rank, 1 <= l < 4"
        lo = "(" if self.open_low else "["
        bounds = f"{lo}{self.low:g}, {self.high:g}]"
        kind = {"int": "an integer", "matrix": "an l x 4 matrix of full row rank, 1 <= l < 4"}
        what = kind.get(self.shape, "a number" if self.shape == () else f"{self.shape[0]} numbers")
        return f"{what} in {bounds}" + ("" if self.unit == "-" else f" {self.unit}")


def _p(shape=(), low=-math.inf, high=math.inf, unit="-", help="", **kw):
    return Param(shape=shape, low=low, high=high, unit=unit, help=help, **kw)


SCHEMA = {
    "run": {
        "name": _p("str", help="run name (letters, digits, - and _)", sweepable=False),
        "seed": _p(
            "int",
            0,
            2**32 - 1,
            help="seed of noise, random axes and sampled targets",
            sweepable=False,
        ),
        "repetitions": _p(
            "int", 1, 10**6, help="noise seeds per point (the rep dimension)", sweepable=False
        ),
        "chunk_size": _p(
            "int",
            1,
            10**7,
            help="rollouts per device per compiled batch (default 256 on a CPU, 8192 on a GPU)",
            sweepable=False,
        ),
    },
    "sim": {
        "duration": _p((), 0.01, 60.0, "s", "simulated time per reach", sweepable=False),
        "dt": _p((), 1e-4, 5e-3, "s", "control and integration period", sweepable=False),
        "max_delay": _p(
            (), 0.0, 0.3, "s", "longest feedback delay any point uses", sweepable=False
        ),
        "reach_margin": _p(
            (),
            0.0,
            5.0,
            "s",
            "time after the planned duration counted as the reaching phase",
            sweepable=False,
        ),
        "speed_threshold": _p(
            (), 0.0, 1.0, "m/s", "hand speed that marks movement", open_low=True, sweepable=False
        ),
        "coupling_pair": _p(
            (2,), 1, 4, help="joints (1-based) of coupling_slope/_r2", sweepable=False
        ),
    },
    "controller": {
        "k": _p((), 0.0, 1e3, "N m s/rad", "field gain (0: transparent)"),
        "eps": _p((), 0.0, 1.0, "-", "non-dissipative share"),
        "C": _p("matrix", help="constraint C qdot = 0, joints q1..q4 in the seed's order"),
        "alpha_max": _p((), 0.0, 1e6, "-", "cap on the modulation alpha", open_low=True),
    },
    "subject": {
        "preset": _p("str", help="base subject", choices=tuple(sorted(subj.PRESETS))),
        "sex": _p("str", help="de Leva table", choices=("male", "female")),
        "height": _p((), 1.0, 2.3, "m"),
        "mass": _p((), 30.0, 200.0, "kg"),
        "pointer_length": _p((), 0.0, 0.4, "m", "rod tip beyond the wrist"),
        "start_posture": _p((4,), -3.2, 3.2, "rad", "joint angles at the start point"),
        "movement_time": _p((), 0.2, 10.0, "s", "planned reach duration"),
        "duration_cv": _p((), 0.0, 0.5, "-", "trial-to-trial variability of the duration"),
        "aim_sd": _p((), 0.0, 0.05, "m", "trial-to-trial scatter of the aim point"),
        "synergy": _p((4,), -100.0, 100.0, "-", "natural coupling row c (c . qdot = 0)"),
        "synergy_stiffness": _p((), 0.0, 100.0, "N m/rad"),
        "synergy_damping": _p((), 0.0, 20.0, "N m s/rad"),
        "hand_stiffness": _p((), 0.0, 5000.0, "N/m"),
        "hand_damping": _p((), 0.0, 500.0, "N s/m"),
        "internal_model_error": _p((), -0.9, 1.0, "-"),
        "exo_adaptation": _p((), 0.0, 1.0, "-", "share of the exo's inertia in the internal model"),
        "noise_sd": _p((), 0.0, 1.0, "-", "signal-dependent motor noise"),
        "noise_floor": _p((), 0.0, 5.0, "N m"),
        "noise_time_constant": _p((), 0.001, 1.0, "s"),
        "feedback_delay": _p((), 0.0, 0.3, "s", "must not exceed sim.max_delay"),
        "joint_damping": _p((), 0.0, 5.0, "N m s/rad"),
    },
    "plant": {
        "gravity_id_error": _p((), -1.0, 1.0, "-", "relative error of the identified gravity"),
        "friction_id_error": _p((), -1.0, 1.0, "-", "relative error of the identified friction"),
        "exo_damping": _p((4,), 0.0, 10.0, "N m s/rad", "true viscous friction"),
        "dry_friction": _p((4,), 0.0, 10.0, "N m", "uncompensated Coulomb friction"),
        "dry_friction_speed": _p((), 0.0, 1.0, "rad/s", open_low=True),
        "torque_limit": _p((4,), 0.0, 500.0, "N m", open_low=True),
        "cuff_stiffness": _p((), 0.0, 1e5, "N/m", open_low=True),
        "cuff_damping": _p((), 0.0, 1e3, "N s/m"),
        "misalignment": _p((3,), -0.1, 0.1, "m", "human minus exo shoulder centre"),
        "encoder_resolution": _p((), 0.0, 0.01, "rad", open_low=True),
        "velocity_filter_hz": _p((), 0.0, 500.0, "Hz", open_low=True),
        "limit_stiffness": _p((), 0.0, 1000.0, "N m/rad"),
        "limit_width": _p((), 0.0, 0.5, "rad", open_low=True),
    },
}
SECTIONS = (
    "include",
    "run",
    "sim",
    "controller",
    "subject",
    "plant",
    "targets",
    "zip",
    "traces",
    "tune",
)
TARGET_KEYS = ("points", "grid", "sample", "check_reachability")
TRACE_KEYS = ("match", "limit")

DEFAULT_RUN = {"name": "sweep", "seed": 0, "repetitions": 1}
DEFAULT_SIM = {
    "duration": 2.0,
    "dt": 0.001,
    "max_delay": 0.0,
    "reach_margin": 0.25,
    "speed_threshold": 0.05,
    "coupling_pair": [2, 4],
}


@dataclass
class Axis:
    """One dimension of the sweep grid; several keys when they are zipped."""

    dim: str
    keys: tuple
    values: dict  # key -> list of n values (numbers, vectors, matrices or strings)

    @property
    def n(self) -> int:
        return len(next(iter(self.values.values())))

    @property
    def controller_only(self) -> bool:
        return all(k.startswith("controller.") for k in self.keys)


@dataclass
class SweepSpec:
    """A validated sweep: fixed values, axes, targets and settings."""

    effective: dict  # the config as given, --set applied (what config.toml holds)
    run: dict
    sim: dict
    fixed: dict  # key -> value of every parameter that is not an axis
    axes: list
    targets: np.ndarray  # (T, 3) offsets from the start point [m], before reachability
    check_reachability: bool
    traces: dict = field(default_factory=dict)
    tune: dict = None  # the validated [tune] section, if any

    @property
    def name(self) -> str:
        return self.run["name"]

    def config_hash(self) -> str:
        return hash_config(self.effective)


def hash_config(effective: dict) -> str:
    canonical = json.dumps(effective, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


# --- loading ----------------------------------------------------------------


def load(path, overrides=()) -> SweepSpec:
    """Read a TOML sweep file, apply ``--set`` overrides, validate, resolve."""
    return resolve(apply_overrides(read_with_includes(path), overrides))


def read_with_includes(path, _seen=()) -> dict:
    """A TOML file with its ``include = ["other.toml", ...]`` merged in.

    Included files come first (paths relative to the including file); the
    including file's tables override theirs key by key. This is how a sweep uses
    the gains ``absynth tune`` wrote: ``include = ["results/tune-x/tuned.toml"]``.
    """
    from pathlib import Path

    path = Path(path)
    if path.resolve() in _seen:
        raise ConfigError(f"{path}: includes itself")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    includes = raw.pop("include", [])
    if isinstance(includes, str):
        includes = [includes]
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise ConfigError(f"{path}: include = {includes!r}: a list of TOML file paths")
    merged = {}
    for inc in includes:
        other = read_with_includes(path.parent / inc, _seen + (path.resolve(),))
        for section, body in other.items():
            if isinstance(body, dict) and isinstance(merged.get(section), dict):
                merged[section].update(body)
            else:
                merged[section] = body
    for section, body in raw.items():
        if isinstance(body, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **body}
        else:
            merged[section] = body
    return merged


def loads(text: str, overrides=()) -> SweepSpec:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}") from None
    return resolve(apply_overrides(raw, overrides))


def apply_overrides(raw: dict, overrides) -> dict:
    """``key=value`` overrides, e.g. ``controller.k=[0.5,1.0]``; values parse as TOML."""
    raw = json.loads(json.dumps(raw))  # deep copy, plain types
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. controller.k=[0.5,1.0]")
        key, text = (s.strip() for s in item.split("=", 1))
        parts = key.split(".")
        if len(parts) not in (2, 3) or not all(parts):
            raise ConfigError(f"--set {item!r}: key must be section.name, e.g. controller.k")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # a bare word: a string such as subject.preset=patient
        table = raw
        for part in parts[:-1]:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise ConfigError(f"--set {item!r}: [{part}] is not a table")
        table[parts[-1]] = value
    return raw


def resolve(raw: dict) -> SweepSpec:
    """Validate a config dict and resolve it into a ``SweepSpec``."""
    for section in raw:
        if section not in SECTIONS:
            raise ConfigError(_unknown(section, SECTIONS, "section"))
    run = dict(DEFAULT_RUN, **_table(raw, "run"))
    sim = dict(DEFAULT_SIM, **_table(raw, "sim"))
    for section, values in (("run", run), ("sim", sim)):
        for key, value in values.items():
            _check_static(section, key, value)
    if not re.fullmatch(r"[A-Za-z0-9_-]+", run["name"]):
        raise ConfigError(f"run.name = {run['name']!r}: use letters, digits, '-' and '_' only")
    steps = sim["duration"] / sim["dt"]
    if abs(steps - round(steps)) > 1e-6 or round(steps) % 10:
        raise ConfigError(
            f"sim.duration = {sim['duration']:g}: must be a whole number of 100 Hz samples "
            f"(10 steps of sim.dt = {sim['dt']:g} s)"
        )
    i, j = sim["coupling_pair"]
    if i == j:
        raise ConfigError(f"sim.coupling_pair = {sim['coupling_pair']}: two different joints")

    rng_seed = run["seed"]
    fixed, axes = {}, []
    for section in ("controller", "subject", "plant"):
        for key, value in _table(raw, section).items():
            full = f"{section}.{key}"
            spec = SCHEMA[section].get(key)
            if spec is None:
                raise ConfigError(_unknown(full, [f"{section}.{k}" for k in SCHEMA[section]]))
            values = _axis_values(full, spec, value, rng_seed)
            if values is None:
                fixed[full] = _check_value(full, spec, value)
            else:
                axes.append(
                    Axis(
                        dim=key,
                        keys=(full,),
                        values={full: [_check_value(full, spec, v) for v in values]},
                    )
                )
    if "subject.feedback_delay" in fixed or any("subject.feedback_delay" in a.keys for a in axes):
        delays = [fixed.get("subject.feedback_delay")] + [
            v for a in axes for v in a.values.get("subject.feedback_delay", [])
        ]
        worst = max(d for d in delays if d is not None)
        if worst > sim["max_delay"] + 1e-12:
            raise ConfigError(
                f"subject.feedback_delay = {worst:g}: exceeds sim.max_delay = "
                f"{sim['max_delay']:g} s (raise sim.max_delay to hold that delay)"
            )
    C_rows = {np.shape(v)[0] for a in axes for v in a.values.get("controller.C", [])}
    if len(C_rows) > 1:
        raise ConfigError(
            f"controller.C axis: matrices have {sorted(C_rows)} rows; one axis must keep l fixed"
        )

    axes = _zip(axes, raw.get("zip", []))
    _unique_dims(axes)
    targets_cfg = _table(raw, "targets")
    targets, check = _targets(targets_cfg, rng_seed)
    traces = _table(raw, "traces")
    for key in traces:
        if key not in TRACE_KEYS:
            raise ConfigError(_unknown(f"traces.{key}", [f"traces.{k}" for k in TRACE_KEYS]))
    traces = {"match": traces.get("match", None), "limit": traces.get("limit", 64)}
    if traces["match"] is not None and not isinstance(traces["match"], dict):
        raise ConfigError(f"traces.match = {traces['match']!r}: a table of dimension = value(s)")
    if not isinstance(traces["limit"], int) or traces["limit"] < 1:
        raise ConfigError(f"traces.limit = {traces['limit']!r}: a positive integer")
    tune = _tune(raw["tune"], axes) if "tune" in raw else None
    effective = {k: v for k, v in raw.items()}
    return SweepSpec(
        effective=effective,
        run=run,
        sim=sim,
        fixed=fixed,
        axes=axes,
        targets=targets,
        check_reachability=check,
        traces=traces,
        tune=tune,
    )


def _table(raw, section):
    value = raw.get(section, {})
    if not isinstance(value, dict):
        raise ConfigError(f"[{section}] must be a table, got {value!r}")
    return value


def _unknown(key, allowed, what="key"):
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"{key}: unknown {what}{hint}; allowed: {', '.join(allowed)}"


def _check_static(section, key, value):
    spec = SCHEMA[section].get(key)
    if spec is None:
        raise ConfigError(_unknown(f"{section}.{key}", [f"{section}.{k}" for k in SCHEMA[section]]))
    if isinstance(value, dict) or (isinstance(value, list) and spec.shape in ((), "int", "str")):
        raise ConfigError(
            f"{section}.{key} = {value!r}: cannot be an axis; must be {spec.allowed()}"
        )
    _check_value(f"{section}.{key}", spec, value)


def _rank(x):
    r = 0
    while isinstance(x, list):
        if not x:
            return r + 1
        x = x[0]
        r += 1
    return r


def _param_rank(spec):
    return (
        {"matrix": 2, "str": 0, "int": 0, "bool": 0}.get(spec.shape, None)
        if isinstance(spec.shape, str)
        else len(spec.shape)
    )


def _axis_values(key, spec, value, seed):
    """The list of axis values, or None when the value is fixed."""
    if isinstance(value, dict):
        if spec.shape != ():
            raise ConfigError(
                f"{key} = {value!r}: linspace/logspace/random axes are for scalar "
                "parameters; give a list of values instead"
            )
        if len(value) != 1 or next(iter(value)) not in ("linspace", "logspace", "random"):
            raise ConfigError(
                f"{key} = {value!r}: an axis table is one of "
                "{ linspace = [a, b, n] }, { logspace = [a, b, n] }, "
                "{ random = { n = N, low = a, high = b } }"
            )
        kind, args = next(iter(value.items()))
        if kind in ("linspace", "logspace"):
            if not (
                isinstance(args, list)
                and len(args) == 3
                and _is_int(args[2])
                and args[2] >= 1
                and all(_is_number(a) for a in args[:2])
            ):
                raise ConfigError(f"{key} = {value!r}: {kind} takes [start, stop, count]")
            fn = np.linspace if kind == "linspace" else np.logspace
            return [float(v) for v in fn(args[0], args[1], int(args[2]))]
        if not (
            isinstance(args, dict)
            and set(args) == {"n", "low", "high"}
            and _is_int(args["n"])
            and args["n"] >= 1
            and _is_number(args["low"])
            and _is_number(args["high"])
            and args["low"] <= args["high"]
        ):
            raise ConfigError(
                f"{key} = {value!r}: random takes {{ n = N, low = a, high = b }} with low <= high"
            )
        rng = np.random.default_rng(np.random.SeedSequence([seed, _stable_hash(key)]))
        return [float(v) for v in rng.uniform(args["low"], args["high"], int(args["n"]))]
    rank, want = _rank(value), _param_rank(spec)
    if rank == want:
        return None
    if rank == want + 1:
        if not value:
            raise ConfigError(f"{key} = []: an axis needs at least one value")
        return list(value)
    raise ConfigError(f"{key} = {value!r}: must be {spec.allowed()}, or a list of those (an axis)")


def _stable_hash(text):
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_int(x):
    return isinstance(x, int) and not isinstance(x, bool)


def _check_value(key, spec: Param, value):
    """Validate one (non-axis) value; returns it in canonical form."""
    bad = ConfigError(f"{key} = {value!r}: must be {spec.allowed()}")
    if spec.shape == "str":
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise bad
        return value
    if spec.shape == "bool":
        if not isinstance(value, bool):
            raise bad
        return value
    if spec.shape == "int":
        if not _is_int(value) or not spec.low <= value <= spec.high:
            raise bad
        return value
    if spec.shape == "matrix":
        if not (
            isinstance(value, list)
            and value
            and all(
                isinstance(r, list) and len(r) == 4 and all(_is_number(x) for x in r) for r in value
            )
        ):
            raise ConfigError(
                f"{key} = {value!r}: C is a list of rows of 4 numbers, e.g. [[0, 0.75, 0, 1]]"
            )
        C = np.array(value, dtype=float)
        if not 1 <= C.shape[0] < 4:
            raise ConfigError(
                f"{key} = {value!r}: C needs 1 to 3 rows (l < n = 4), got {C.shape[0]}"
            )
        if np.linalg.matrix_rank(C) < C.shape[0]:
            raise ConfigError(
                f"{key} = {value!r}: C must have full row rank (independent, non-zero rows)"
            )
        return C.tolist()
    if spec.shape == ():
        if not _is_number(value):
            raise bad
        values = [float(value)]
    else:
        if not (
            isinstance(value, list)
            and len(value) == spec.shape[0]
            and all(_is_number(v) for v in value)
        ):
            raise bad
        values = [float(v) for v in value]
    for v in values:
        if v < spec.low or v > spec.high or (spec.open_low and v == spec.low):
            raise bad
    if key == "subject.synergy" and not any(values):
        raise ConfigError(f"{key} = {value!r}: the synergy row must not be zero")
    if key == "sim.coupling_pair":
        return [int(v) for v in values]
    return values[0] if spec.shape == () else values


def _zip(axes, groups):
    if not isinstance(groups, list):
        raise ConfigError('[[zip]] must be an array of tables: [[zip]] keys = ["a.b", "c.d"]')
    by_key = {a.keys[0]: a for a in axes}
    used = set()
    zipped = []
    for g, group in enumerate(groups):
        keys = group.get("keys") if isinstance(group, dict) else None
        well_formed = (
            isinstance(keys, list) and len(keys) >= 2 and all(isinstance(k, str) for k in keys)
        )
        if not isinstance(group, dict) or set(group) != {"keys"} or not well_formed:
            raise ConfigError(
                f'zip[{g}] = {group!r}: needs keys = ["section.name", ...] (two or more axes)'
            )
        for key in keys:
            if key not in by_key:
                raise ConfigError(
                    f"zip[{g}]: {key} is not an axis of this sweep (axes: "
                    f"{', '.join(by_key) or 'none'})"
                )
            if key in used:
                raise ConfigError(f"zip[{g}]: {key} is already in another zip group")
            used.add(key)
        lengths = {k: by_key[k].n for k in keys}
        if len(set(lengths.values())) != 1:
            detail = ", ".join(f"{k} ({n} values)" for k, n in lengths.items())
            raise ConfigError(f"zip[{g}]: keys must have equal lengths: {detail}")
        zipped.append(
            Axis(
                dim="_".join(k.split(".")[1] for k in keys),
                keys=tuple(keys),
                values={k: by_key[k].values[k] for k in keys},
            )
        )
    out = []
    for a in axes:  # a zip group takes the place of its first key
        if a.keys[0] in used:
            for z in zipped:
                if z.keys[0] == a.keys[0]:
                    out.append(z)
        else:
            out.append(a)
    return out


def _unique_dims(axes):
    seen = {}
    for a in axes:
        if a.dim in seen or a.dim in ("target", "rep"):
            # a clash of last parts: fall back to the full keys
            a.dim = "_".join(k.replace(".", "_") for k in a.keys)
        seen[a.dim] = a


def _targets(cfg, seed):
    for key in cfg:
        if key not in TARGET_KEYS:
            raise ConfigError(_unknown(f"targets.{key}", [f"targets.{k}" for k in TARGET_KEYS]))
    check = cfg.get("check_reachability", True)
    if not isinstance(check, bool):
        raise ConfigError(f"targets.check_reachability = {check!r}: true or false")
    given = [k for k in ("points", "grid", "sample") if k in cfg]
    if len(given) > 1:
        raise ConfigError(f"[targets]: give one of points, grid, sample, not {', '.join(given)}")
    if not given:
        return np.array([subj.SEED_TARGET]), check
    kind = given[0]
    value = cfg[kind]
    if kind == "points":
        if not (
            isinstance(value, list)
            and value
            and all(
                isinstance(p, list) and len(p) == 3 and all(_is_number(x) for x in p) for p in value
            )
        ):
            raise ConfigError(
                f"targets.points = {value!r}: a list of [x, y, z] offsets from the start point [m]"
            )
        pts = np.array(value, dtype=float)
    elif kind == "grid":
        if not (isinstance(value, dict) and set(value) == {"x", "y", "z"}):
            raise ConfigError(
                f"targets.grid = {value!r}: needs x, y, z, each [start, stop, "
                "count] or one number [m]"
            )
        ranges = []
        for ax in "xyz":
            r = value[ax]
            if _is_number(r):
                ranges.append(np.array([float(r)]))
            elif (
                isinstance(r, list)
                and len(r) == 3
                and _is_int(r[2])
                and r[2] >= 1
                and all(_is_number(v) for v in r[:2])
            ):
                ranges.append(np.linspace(r[0], r[1], r[2]))
            else:
                raise ConfigError(f"targets.grid.{ax} = {r!r}: [start, stop, count] or a number")
        pts = np.stack(np.meshgrid(*ranges, indexing="ij"), axis=-1).reshape(-1, 3)
    else:
        if not (
            isinstance(value, dict)
            and set(value) == {"n", "low", "high"}
            and _is_int(value["n"])
            and value["n"] >= 1
            and all(
                isinstance(value[b], list)
                and len(value[b]) == 3
                and all(_is_number(v) for v in value[b])
                for b in ("low", "high")
            )
        ):
            raise ConfigError(
                f"targets.sample = {value!r}: {{ n = N, low = [x, y, z], high = [x, y, z] }}"
            )
        rng = np.random.default_rng(np.random.SeedSequence([seed, _stable_hash("targets")]))
        pts = rng.uniform(value["low"], value["high"], (value["n"], 3))
    if np.abs(pts).max() > 1.5:
        raise ConfigError(
            f"targets.{kind}: offsets are in metres from the start point; "
            f"{np.abs(pts).max():g} m is beyond any arm"
        )
    return pts, check


# --- tuning -----------------------------------------------------------------

FREE_PARAMS = {  # free parameter -> default bounds
    "controller.k": (0.0, 5.0),
    "controller.eps": (0.0, 1.0),
    "controller.C": (-1.0, 1.0),
    "controller.alpha_max": (1.0, 100.0),
}
TUNE_KEYS = (
    "free",
    "bounds",
    "steps",
    "learning_rate",
    "schedule",
    "gradient",
    "resample",
    "loss",
    "holdout",
)
LOSS_KEYS = {
    "hand_path": 1e4,
    "energy": 10.0,
    "constraint": 100.0,
    "residual_target": 0.0,
    "coordination": 0.0,
    "coordination_reference": "healthy",
}
HOLDOUT_KEYS = ("repetitions", "seed", "points")
_TUNE_ALLOWED = {
    "steps": ("an integer in [1, 100000]", lambda v: _is_int(v) and 1 <= v <= 100000, 50),
    "learning_rate": ("a number in (0, 10]", lambda v: _is_number(v) and 0 < v <= 10, 0.05),
    "schedule": (
        "'constant', 'cosine' or 'exponential'",
        lambda v: v in ("constant", "cosine", "exponential"),
        "cosine",
    ),
    "gradient": (
        "'auto', 'forward' or 'reverse'",
        lambda v: v in ("auto", "forward", "reverse"),
        "auto",
    ),
    "resample": ("true or false", lambda v: isinstance(v, bool), False),
}


def _tune(raw, axes):
    """Validate ``[tune]``; the start values come from ``[controller]``."""
    if not isinstance(raw, dict):
        raise ConfigError(f"[tune] must be a table, got {raw!r}")
    for key in raw:
        if key not in TUNE_KEYS:
            raise ConfigError(_unknown(f"tune.{key}", [f"tune.{k}" for k in TUNE_KEYS]))
    controller_axes = [k for a in axes for k in a.keys if k.startswith("controller.")]
    if controller_axes:
        raise ConfigError(
            f"{controller_axes[0]}: a tuning run starts from fixed controller "
            "values; give one value (the start), not an axis"
        )
    free = raw.get("free", ["controller.k", "controller.eps"])
    if not (
        isinstance(free, list)
        and free
        and all(f in FREE_PARAMS for f in free)
        and len(set(free)) == len(free)
    ):
        raise ConfigError(
            f"tune.free = {free!r}: a list of distinct parameters from {', '.join(FREE_PARAMS)}"
        )
    bounds = {k: list(FREE_PARAMS[k]) for k in free}
    given = raw.get("bounds", {})
    if not isinstance(given, dict):
        raise ConfigError(f"tune.bounds = {given!r}: a table of parameter = [low, high]")
    for key, b in given.items():
        if key not in free:
            raise ConfigError(f"tune.bounds.{key}: not a free parameter ({', '.join(free)})")
        if not (
            isinstance(b, list) and len(b) == 2 and all(_is_number(x) for x in b) and b[0] < b[1]
        ):
            raise ConfigError(f"tune.bounds.{key} = {b!r}: [low, high] with low < high")
        spec = SCHEMA["controller"][key.split(".")[1]]
        if key != "controller.C" and (b[0] < spec.low or b[1] > spec.high):
            raise ConfigError(
                f"tune.bounds.{key} = {b!r}: must lie in [{spec.low:g}, {spec.high:g}]"
            )
        bounds[key] = [float(b[0]), float(b[1])]
    out = {"free": free, "bounds": bounds}
    for key, (allowed, ok, default) in _TUNE_ALLOWED.items():
        value = raw.get(key, default)
        if not ok(value):
            raise ConfigError(f"tune.{key} = {value!r}: must be {allowed}")
        out[key] = value
    loss = dict(LOSS_KEYS)
    given = raw.get("loss", {})
    if not isinstance(given, dict):
        raise ConfigError(f"tune.loss = {given!r}: a table of weights")
    for key, value in given.items():
        if key not in LOSS_KEYS:
            raise ConfigError(_unknown(f"tune.loss.{key}", [f"tune.loss.{k}" for k in LOSS_KEYS]))
        if key == "coordination_reference":
            if value not in subj.PRESETS:
                raise ConfigError(
                    f"tune.loss.{key} = {value!r}: one of {', '.join(sorted(subj.PRESETS))}"
                )
        elif not (_is_number(value) and value >= 0):
            raise ConfigError(f"tune.loss.{key} = {value!r}: a number >= 0")
        loss[key] = value
    if not any(loss[k] for k in ("hand_path", "energy", "constraint", "coordination")):
        raise ConfigError("tune.loss: every weight is 0; nothing to minimise")
    if "controller.C" in free and loss["constraint"] and not loss["coordination"]:
        raise ConfigError(
            "tune.free frees controller.C under a constraint penalty alone: a "
            "free C can always be chosen to be 'met'; weight "
            "tune.loss.coordination instead"
        )
    out["loss"] = loss
    holdout = raw.get("holdout", {})
    if not isinstance(holdout, dict):
        raise ConfigError(f"tune.holdout = {holdout!r}: a table")
    for key in holdout:
        if key not in HOLDOUT_KEYS:
            raise ConfigError(
                _unknown(f"tune.holdout.{key}", [f"tune.holdout.{k}" for k in HOLDOUT_KEYS])
            )
    out["holdout"] = {
        "repetitions": holdout.get("repetitions", 4),
        "seed": holdout.get("seed", 1_000_003),
        "points": holdout.get("points"),
    }
    if not (_is_int(out["holdout"]["repetitions"]) and out["holdout"]["repetitions"] >= 0):
        raise ConfigError(
            f"tune.holdout.repetitions = {out['holdout']['repetitions']!r}: an integer >= 0 "
            "(0: no held-out evaluation)"
        )
    if not (_is_int(out["holdout"]["seed"]) and 0 <= out["holdout"]["seed"] < 2**32):
        raise ConfigError(f"tune.holdout.seed = {out['holdout']['seed']!r}: an integer seed")
    return out


# --- writing ----------------------------------------------------------------


def dumps_toml(config: dict) -> str:
    """TOML text of a config dict (tables of scalars, strings, lists, inline tables)."""
    lines = []
    for section, body in config.items():
        if isinstance(body, list):  # array of tables ([[zip]])
            for table in body:
                lines.append(f"[[{section}]]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
                lines.append("")
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
        lines.append("")
    return "\n".join(lines)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")

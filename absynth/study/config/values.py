"""One config value, or an axis of values, checked against its ``Param``.

A scalar (or a vector, or a matrix for ``controller.C``) is a fixed value; a list
of those, or a ``linspace`` / ``logspace`` / ``random`` table, is an axis.
"""

import numpy as np

from absynth.study.config.schema import (
    ConfigError,
    Param,
    _is_rows,
    _stable_hash,
    is_int,
    is_number,
)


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
        {"matrix": 2, "square": 2, "str": 0, "int": 0, "bool": 0}.get(spec.shape, None)
        if isinstance(spec.shape, str)
        else len(spec.shape)
    )


def axis_values(key, spec, value, seed):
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
                and is_int(args[2])
                and args[2] >= 1
                and all(is_number(a) for a in args[:2])
            ):
                raise ConfigError(f"{key} = {value!r}: {kind} takes [start, stop, count]")
            fn = np.linspace if kind == "linspace" else np.logspace
            return [float(v) for v in fn(args[0], args[1], int(args[2]))]
        if not (
            isinstance(args, dict)
            and set(args) == {"n", "low", "high"}
            and is_int(args["n"])
            and args["n"] >= 1
            and is_number(args["low"])
            and is_number(args["high"])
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


def check_value(key, spec: Param, value):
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
        if not is_int(value) or not spec.low <= value <= spec.high:
            raise bad
        return value
    if spec.shape == "matrix":
        if not _is_rows(value, 4):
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
    if spec.shape == "square":
        if not _is_rows(value, 4) or len(value) != 4:
            raise bad
        K = np.array(value, dtype=float)
        if np.any((K < spec.low) | (K > spec.high)):
            raise bad
        return K.tolist()
    if spec.shape == ():
        if not is_number(value):
            raise bad
        values = [float(value)]
    else:
        if not (
            isinstance(value, list)
            and len(value) == spec.shape[0]
            and all(is_number(v) for v in value)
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

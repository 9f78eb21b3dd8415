"""The ``[targets]`` table: points, a workspace grid or a seeded sample of target offsets."""

import numpy as np

from absynth.sim import subject as subj
from absynth.study.config.schema import (
    TARGET_KEYS,
    ConfigError,
    _is_rows,
    _stable_hash,
    is_int,
    is_number,
    unknown,
)


def parse(cfg, seed):
    for key in cfg:
        if key not in TARGET_KEYS:
            raise ConfigError(unknown(f"targets.{key}", [f"targets.{k}" for k in TARGET_KEYS]))
    check = cfg.get("check_reachability", True)
    if not isinstance(check, bool):
        raise ConfigError(f"targets.check_reachability = {check!r}: true or false")
    given = [k for k in ("points", "grid", "sample") if k in cfg]
    if len(given) > 1:
        raise ConfigError(f"[targets]: give one of points, grid, sample, not {', '.join(given)}")
    if not given:
        return np.array([subj.PAPER_TARGET]), check
    kind = given[0]
    value = cfg[kind]
    if kind == "points":
        if not _is_rows(value, 3):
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
            if is_number(r):
                ranges.append(np.array([float(r)]))
            elif (
                isinstance(r, list)
                and len(r) == 3
                and is_int(r[2])
                and r[2] >= 1
                and all(is_number(v) for v in r[:2])
            ):
                ranges.append(np.linspace(r[0], r[1], r[2]))
            else:
                raise ConfigError(f"targets.grid.{ax} = {r!r}: [start, stop, count] or a number")
        pts = np.stack(np.meshgrid(*ranges, indexing="ij"), axis=-1).reshape(-1, 3)
    else:
        if not (
            isinstance(value, dict)
            and set(value) == {"n", "low", "high"}
            and is_int(value["n"])
            and value["n"] >= 1
            and all(
                isinstance(value[b], list)
                and len(value[b]) == 3
                and all(is_number(v) for v in value[b])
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

"""A sweep's axes: an ``Axis`` per swept key or ``[[zip]]`` group (keys varied
together), and the names of their dimensions in ``metrics.nc``.
"""

import dataclasses
from dataclasses import dataclass

from absynth.sim import metrics
from absynth.study.config import protocol_config
from absynth.study.config.schema import (
    ConfigError,
)


@dataclass(frozen=True)
class Axis:
    """One dimension of the sweep grid; several keys when they are zipped."""

    dim: str
    keys: tuple
    values: dict  # key -> list of n values (numbers, vectors, matrices or strings)
    labels: tuple | None = None  # a zip group's name for each of its settings

    @property
    def n(self) -> int:
        return len(next(iter(self.values.values())))

    @property
    def controller_only(self) -> bool:
        return all(k.startswith("controller.") for k in self.keys)


def zip_axes(axes, groups):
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
        if not isinstance(group, dict) or not {"keys"} <= set(group) <= {"keys", "name", "labels"}:
            well_formed = False
        if not well_formed:
            raise ConfigError(
                f'zip[{g}] = {group!r}: needs keys = ["section.name", ...] (two or more axes) '
                'and optionally name = "its dimension" and labels = ["one per setting", ...]'
            )
        name = group.get("name", "_".join(k.split(".")[1] for k in keys))
        if not (isinstance(name, str) and name.isidentifier()) or name in RESERVED_NAMES:
            raise ConfigError(
                f"zip[{g}].name = {name!r}: a name for the dimension (letters, digits, _), "
                "not one the dataset already uses (a metric, target, rep, trial, ...)"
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
        labels = group.get("labels")
        n = next(iter(lengths.values()))
        if labels is not None and not (
            isinstance(labels, list)
            and len(labels) == n
            and all(isinstance(x, str) and x for x in labels)
            and len(set(labels)) == n
        ):
            raise ConfigError(
                f"zip[{g}].labels = {labels!r}: {n} different names, one per setting, in order"
            )
        zipped.append(
            Axis(
                dim=name,
                keys=tuple(keys),
                values={k: by_key[k].values[k] for k in keys},
                labels=tuple(labels) if labels is not None else None,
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


# Names an axis's dimension or coordinate cannot take: the dataset's variables (every
# metric, the learning keys) and its other coordinates. A clash takes the full key:
# a sweep over subject.movement_time has the dimension subject_movement_time beside
# the movement_time metric.
RESERVED_NAMES = frozenset(
    metrics.METRIC_NAMES
    + protocol_config.LEARNING_KEYS
    + ("target", "target_x", "target_y", "target_z", "rep", "seed")
    + ("trial", "block", "trial_in_block", "trial_of_protocol", "C_row", "joint")
)


def coordinate_name(key: str) -> str:
    """The dataset name of a swept key: its last part, or the full key where reserved."""
    name = key.split(".")[1]
    return key.replace(".", "_") if name in RESERVED_NAMES else name


def unique_dims(axes):
    """The axes with unique dimension names: a clash of last parts takes the full keys."""
    out, seen = [], set()
    for a in axes:
        if a.dim in seen or a.dim in RESERVED_NAMES:
            a = dataclasses.replace(a, dim="_".join(k.replace(".", "_") for k in a.keys))
        seen.add(a.dim)
        out.append(a)
    return out

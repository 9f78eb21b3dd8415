"""What each parameter of a rollout means: its unit and its physically allowed range.

Every parameter pytree of the simulation (``FieldParams``, ``SubjectParams``,
``PlantParams``) and the static ``SimConfig`` has a table of ``Info`` beside it,
field by field; the study layer's schema (what a config may set, with which
unit and range) is derived from these tables and the types' own fields, never
retyped. Defaults live with the types too (``FIELD_DEFAULTS``, the subject
presets, ``Plant.defaults``, ``SimConfig``'s field defaults).
"""

import math
from typing import NamedTuple


class Info(NamedTuple):
    """Unit, allowed range and a one-line meaning of one parameter."""

    unit: str
    low: float = -math.inf
    high: float = math.inf
    help: str = ""
    open_low: bool = False  # low itself excluded
    # () a scalar, (n,) a vector, "matrix" a constraint matrix, "square" a 4 x 4 matrix
    shape: tuple | str = ()


def check_table(table: dict, fields, owner: str):
    """Fail at import if a parameter type and its ``Info`` table disagree."""
    if set(table) != set(fields):
        raise AssertionError(
            f"{owner}: Info table and fields differ: {sorted(set(table) ^ set(fields))}"
        )


class Assumption(NamedTuple):
    """A value the model assumes: the range a referee would accept, and where it comes from.

    ``provenance`` begins with "literature:", "assumed:" or "calibrated:" (then
    ``subject.CALIBRATED`` says to which of the seed's results). With ``factor`` the
    range multiplies the default (every entry of a vector by one factor).
    """

    low: float
    high: float
    provenance: str
    factor: bool = False


def check_assumptions(table: dict, fields, owner: str):
    """Fail at import if an assumption names no parameter or its range is empty."""
    unknown = set(table) - set(fields)
    bad = [k for k, a in table.items() if not a.low <= a.high]
    if unknown or bad:
        raise AssertionError(f"{owner}: assumptions of no field {sorted(unknown)}, empty {bad}")

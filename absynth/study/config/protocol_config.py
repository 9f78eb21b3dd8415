"""The ``[protocol]`` table of a sweep: each point as ordered trials of a learning subject.

Without it a point is one reach of a naive subject (and ``metrics.nc`` has no
``trial`` dimension). With it, each point is a protocol (``absynth.sim.protocol``):

    [protocol]
    familiarisation = 10     # practice trials before the first block, in its field (not recorded)
    trials = 8               # recorded trials of a block that gives no length (default 1)

    [[protocol.blocks]]      # optional; default: one block of the point's own field
    name = "exposure"        # no k: the point's own controller (its [controller] and axes)

    [[protocol.blocks]]
    name = "washout"
    trials = 8
    k = 0.0                  # a block's own field, the same for every point (eps, C optional)

The subject's two-rate learner carries from trial to trial, so a block after
another sees what the subject learnt in it; trial ``t`` of the whole protocol
adds ``t`` to each point's noise seed (so trials differ, and a protocol of one
trial has the point's own seed). ``metrics.nc`` gets a ``trial`` dimension
over the recorded trials, labelled by ``block`` and ``trial_in_block``.
"""

import numpy as np

from absynth.sim import protocol as protocol_lib
from absynth.sim.controller import FIELD_DEFAULTS
from absynth.study.config.schema import SCHEMA, ConfigError, is_int, is_number, unknown

PROTOCOL_KEYS = ("familiarisation", "trials", "blocks")
BLOCK_KEYS = ("name", "trials", "k", "eps", "C")
LEARNING_KEYS = ("learnt", "felt")  # per recorded trial: what was expected, what was felt
MAX_TRIALS = 10_000  # every trial is a step of one compiled scan: a bound on a typo


def parse(raw, fixed: dict, axes: list) -> dict:
    """Validate ``[protocol]``: ``{"familiarisation", "blocks": [{"name", "trials", "field"}]}``.

    A block's ``field`` is None (the point's own controller) or ``{"k", "eps", "C"}``.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"[protocol] must be a table, got {raw!r}")
    for key in raw:
        if key not in PROTOCOL_KEYS:
            raise ConfigError(unknown(f"protocol.{key}", [f"protocol.{k}" for k in PROTOCOL_KEYS]))
    fam = raw.get("familiarisation", 0)
    if not (is_int(fam) and 0 <= fam <= MAX_TRIALS):
        raise ConfigError(
            f"protocol.familiarisation = {fam!r}: a whole number of practice trials in "
            f"[0, {MAX_TRIALS}]"
        )
    default_trials = raw.get("trials", 1)
    _check_trials("protocol.trials", default_trials)
    given = raw.get("blocks", [{"name": "trial"}])
    if not (isinstance(given, list) and given and all(isinstance(b, dict) for b in given)):
        raise ConfigError(
            f"protocol.blocks = {given!r}: an array of tables, [[protocol.blocks]] "
            "with name, trials and optionally k, eps, C"
        )
    rows = _C_rows(fixed, axes)
    law = fixed.get("controller.law", "constraint")
    blocks, names = [], set()
    for i, b in enumerate(given):
        where = f"protocol.blocks[{i}]"
        for key in b:
            if key not in BLOCK_KEYS:
                raise ConfigError(unknown(f"{where}.{key}", [f"{where}.{k}" for k in BLOCK_KEYS]))
        name = b.get("name", f"block{i}")
        if not isinstance(name, str) or not name or name in names:
            raise ConfigError(f"{where}.name = {name!r}: a name no other block has")
        names.add(name)
        n = b.get("trials", default_trials)
        _check_trials(f"{where}.trials", n)
        field = _block_field(where, b, rows)
        if field is not None and law != "constraint":
            raise ConfigError(
                f"{where}.k: a block's own field is the constraint law's (k, eps, C); with "
                f"controller.law = {law!r} a block runs each point's own controller (omit k)"
            )
        blocks.append({"name": name, "trials": n, "field": field})
    if sum(b["trials"] for b in blocks) + fam > MAX_TRIALS:
        raise ConfigError(f"[protocol]: more than {MAX_TRIALS} trials in all")
    return {"familiarisation": fam, "blocks": blocks}


def _check_trials(where, n):
    if not (is_int(n) and 1 <= n <= MAX_TRIALS):
        raise ConfigError(
            f"{where} = {n!r}: a whole number of recorded trials in [1, {MAX_TRIALS}]"
        )


def _C_rows(fixed, axes) -> int:
    """The rows l of the sweep's C (every block's C must have as many)."""
    if "controller.C" in fixed:
        return np.shape(fixed["controller.C"])[0]
    for a in axes:
        if "controller.C" in a.values:
            return np.shape(a.values["controller.C"][0])[0]
    return np.shape(FIELD_DEFAULTS.C)[0]


def _block_field(where, b, rows):
    """A block's own field, or None where it gives no k (the point's own)."""
    if "k" not in b:
        extra = [k for k in ("eps", "C") if k in b]
        if extra:
            raise ConfigError(
                f"{where}.{extra[0]}: a block sets its own field with k (and eps, C); "
                "without k it runs each point's own controller"
            )
        return None
    k, eps = b["k"], b.get("eps", 0.0)
    for key, value in (("k", k), ("eps", eps)):
        spec = SCHEMA["controller"][key]
        if not (is_number(value) and spec.low <= value <= spec.high):
            raise ConfigError(f"{where}.{key} = {value!r}: must be {spec.allowed()}")
    C = b.get("C")
    if C is None:
        if k > 0:
            raise ConfigError(f"{where}.C: required where k > 0 (the coordination it imposes)")
        return {"k": float(k), "eps": float(eps), "C": None}  # transparent: any C
    else:
        good = (
            isinstance(C, list)
            and all(isinstance(r, list) and len(r) == 4 and all(is_number(v) for v in r) for r in C)
            and len(C) == rows
        )
        if not good or np.linalg.matrix_rank(np.asarray(C, float)) < rows:
            raise ConfigError(
                f"{where}.C = {C!r}: a {rows} x 4 matrix of full row rank (as many rows as "
                "the sweep's controller.C)"
            )
    return {"k": float(k), "eps": float(eps), "C": [[float(v) for v in r] for r in C]}


def trials(spec_protocol: dict, C_rows: int):
    """``(protocol.Trials of every trial, recorded trial indices, block name per recorded)``."""
    parts, recorded, labels, in_block = [], [], [], []
    start = 0
    first = spec_protocol["blocks"][0]
    schedule = [(None, spec_protocol["familiarisation"], first["field"])]
    schedule += [(b["name"], b["trials"], b["field"]) for b in spec_protocol["blocks"]]
    for name, n, f in schedule:
        if n == 0:
            continue
        offsets = np.arange(start, start + n)
        parts.append(protocol_lib.block(n, C_rows, seed_offsets=offsets, **(f or {})))
        if name is not None:
            recorded.extend(range(start, start + n))
            labels.extend([name] * n)
            in_block.extend(range(n))
        start += n
    return (
        protocol_lib.concat(*parts),
        np.asarray(recorded),
        np.asarray(labels),
        np.asarray(in_block),
    )


class Schedule:
    """A spec's ``[protocol]`` as the engine runs it: every trial's row, which are recorded."""

    def __init__(self, plan, plant):
        sc, _ = plan.scenarios(np.zeros(1, int), plant)
        rows = np.shape(sc.field.C)[-2]
        self.rows, self.recorded, self.block, self.in_block = trials(plan.spec.protocol, rows)

    @property
    def n(self) -> int:
        """Recorded trials per point."""
        return len(self.recorded)

    @property
    def n_trials(self) -> int:
        """Trials per point, practice included."""
        return len(self.rows.k)

    def args(self, transparent, learnt):
        """``Engine.run_trials``'s ``(rows, state, transparent)`` for lanes that start
        from ``learnt`` (a chunk's naive subjects: the practice trials familiarise them)."""
        return self.rows, learnt, np.asarray(transparent, bool)

    def run(self, engine, program, sc, axes, transparent, size=None, reference=None):
        """The recorded trials of lanes that start from ``sc.learnt``, through
        ``engine``: one dict of ``(lanes, recorded trials, ...)`` arrays, the program's
        (finished against ``reference``, as ``Engine.run_trials`` does) and
        ``LEARNING_KEYS``."""
        rows, learnt, off = self.args(transparent, sc.learnt)
        _, out = engine.run_trials(
            program, sc, axes, rows, learnt, off, size, recorded=self.recorded, reference=reference
        )
        return out["outcome"] | {k: out[k] for k in LEARNING_KEYS}


def schedule_of(plan, plant) -> Schedule | None:
    """The plan's ``Schedule``, None without a ``[protocol]`` (one naive reach a point)."""
    return Schedule(plan, plant) if plan.spec.protocol else None

"""The ``[tune]`` table of a tuning config: what is free, its bounds, the loss, the held-out set."""

from absynth.sim import subject as subj
from absynth.study.config.schema import SCHEMA, ConfigError, is_int, is_number, unknown

FREE_PARAMS = {  # free parameter -> default bounds
    "controller.k": (0.0, 5.0),
    "controller.eps": (0.0, 1.0),
    "controller.C": (-1.0, 1.0),
    "controller.alpha_max": (1.0, 100.0),
    "controller.K": (-20.0, 20.0),  # the viscous law's entries, each
    "controller.kp": (0.0, 50.0),
    "controller.kd": (0.0, 5.0),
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
    "blocks",
    "risk",
    "cvar_alpha",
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
    "steps": ("an integer in [1, 100000]", lambda v: is_int(v) and 1 <= v <= 100000, 50),
    "learning_rate": ("a number in (0, 10]", lambda v: is_number(v) and 0 < v <= 10, 0.05),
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
    # Over a population's subjects: the mean of their losses, or its worst tail (the mean
    # of the worst cvar_alpha share of subjects; Rockafellar & Uryasev 2000).
    "risk": ("'mean' or 'cvar'", lambda v: v in ("mean", "cvar"), "mean"),
    "cvar_alpha": ("a number in (0, 1]", lambda v: is_number(v) and 0 < v <= 1, 0.1),
}


# What a law may free: the constraint law's k, eps, C and alpha_max; the viscous law's
# k where a named form sets K's shape, else K's entries.
LAW_FREE = {
    "constraint": ("controller.k", "controller.eps", "controller.C", "controller.alpha_max"),
    "form": ("controller.k", "controller.C"),
    "matrix": ("controller.K",),
    "elastic": ("controller.kp", "controller.kd"),
}
DEFAULT_FREE = {
    "constraint": ["controller.k", "controller.eps"],
    "form": ["controller.k"],
    "matrix": ["controller.K"],
    "elastic": ["controller.kp", "controller.kd"],
}


def parse(raw, axes, fixed=None):
    """Validate ``[tune]``; the start values come from ``[controller]`` (``fixed``: its
    fixed values, which say the field law)."""
    fixed = fixed or {}
    law = fixed.get("controller.law", "constraint")
    kind = (
        law
        if law in ("constraint", "elastic")
        else ("form" if "controller.K_form" in fixed else "matrix")
    )
    if not isinstance(raw, dict):
        raise ConfigError(f"[tune] must be a table, got {raw!r}")
    for key in raw:
        if key not in TUNE_KEYS:
            raise ConfigError(unknown(f"tune.{key}", [f"tune.{k}" for k in TUNE_KEYS]))
    controller_axes = [k for a in axes for k in a.keys if k.startswith("controller.")]
    if controller_axes:
        raise ConfigError(
            f"{controller_axes[0]}: a tuning run starts from fixed controller "
            "values; give one value (the start), not an axis"
        )
    free = raw.get("free", DEFAULT_FREE[kind])
    if not (
        isinstance(free, list)
        and free
        and all(f in FREE_PARAMS for f in free)
        and len(set(free)) == len(free)
    ):
        raise ConfigError(
            f"tune.free = {free!r}: a list of distinct parameters from {', '.join(FREE_PARAMS)}"
        )
    wrong = [f for f in free if f not in LAW_FREE[kind]]
    if wrong:
        what = {"constraint": "the constraint law", "form": "the viscous law with K_form",
                "matrix": "the viscous law with a K matrix", "elastic": "the elastic law",
                }[kind]  # fmt: skip
        raise ConfigError(
            f"tune.free: {wrong[0]} is not a parameter of {what}; free "
            f"{', '.join(LAW_FREE[kind])}"
        )
    bounds = {k: list(FREE_PARAMS[k]) for k in free}
    given = raw.get("bounds", {})
    if not isinstance(given, dict):
        raise ConfigError(f"tune.bounds = {given!r}: a table of parameter = [low, high]")
    for key, b in given.items():
        if key not in free:
            raise ConfigError(f"tune.bounds.{key}: not a free parameter ({', '.join(free)})")
        if not (
            isinstance(b, list) and len(b) == 2 and all(is_number(x) for x in b) and b[0] < b[1]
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
    out["loss"] = _loss(raw.get("loss", {}), free)
    out["holdout"] = _holdout(raw.get("holdout", {}))
    blocks = raw.get("blocks")
    if blocks is not None and not (
        isinstance(blocks, list) and blocks and all(isinstance(b, str) for b in blocks)
    ):
        raise ConfigError(f"tune.blocks = {blocks!r}: a list of [[protocol.blocks]] names")
    out["blocks"] = blocks  # None: every recorded trial (checked against [protocol] later)
    return out


def _loss(given, free):
    """``tune.loss``: the weights, defaults filled in."""
    loss = dict(LOSS_KEYS)
    if not isinstance(given, dict):
        raise ConfigError(f"tune.loss = {given!r}: a table of weights")
    for key, value in given.items():
        if key not in LOSS_KEYS:
            raise ConfigError(unknown(f"tune.loss.{key}", [f"tune.loss.{k}" for k in LOSS_KEYS]))
        if key == "coordination_reference":
            if value not in subj.PRESETS:
                raise ConfigError(
                    f"tune.loss.{key} = {value!r}: one of {', '.join(sorted(subj.PRESETS))}"
                )
        elif not (is_number(value) and value >= 0):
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
    return loss


def _holdout(holdout):
    """``tune.holdout``: the held-out reaches the tuned gains are judged on."""
    if not isinstance(holdout, dict):
        raise ConfigError(f"tune.holdout = {holdout!r}: a table")
    for key in holdout:
        if key not in HOLDOUT_KEYS:
            raise ConfigError(
                unknown(f"tune.holdout.{key}", [f"tune.holdout.{k}" for k in HOLDOUT_KEYS])
            )
    h = {
        "repetitions": holdout.get("repetitions", 4),
        "seed": holdout.get("seed", 1_000_003),
        "points": holdout.get("points"),
    }
    if not (is_int(h["repetitions"]) and h["repetitions"] >= 0):
        raise ConfigError(
            f"tune.holdout.repetitions = {h['repetitions']!r}: an integer >= 0 "
            "(0: no held-out evaluation)"
        )
    if not (is_int(h["seed"]) and 0 <= h["seed"] < 2**32):
        raise ConfigError(f"tune.holdout.seed = {h['seed']!r}: an integer seed")
    return h

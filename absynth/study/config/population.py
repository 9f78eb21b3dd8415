"""A population of simulated subjects: ``[subject] population = { ... }``.

    [subject]
    population = { n = 64, seed = 1, preset = "healthy", sex = "both",
                   vary = { synergy_stiffness = [0.8, 3.0], feedback_delay = [0.03, 0.06],
                            learning_rate_slow = { normal = [0.02, 0.005] } } }

samples ``n`` subjects reproducibly from ``seed``. Anthropometry: each subject's
sex (``sex = "both"``: male or female with equal odds; or all ``"male"`` or all
``"female"``), then stature and body mass from that sex's distribution, a
bivariate normal of stature and ln(mass) with the ANSUR II statistics below.
Behaviour: people differ in how they move, not only in size. Unless
``behaviour = false`` (anthropometry alone), every subject's synergy,
stiffnesses, pace and learning rates are its preset's times a factor drawn from
the ranges of ``BEHAVIOUR`` below, each with its provenance; a parameter fixed
in ``[subject]`` or drawn by ``vary`` is not.
Parameters of ``vary``: every key of ``vary`` is a continuous scalar subject
parameter drawn uniformly from ``[low, high]`` or from ``{ normal = [mean, sd] }``
(clipped to the parameter's allowed range), or a vector parameter (``synergy``,
``start_posture``) drawn component by component between two vectors
(``synergy = [[0, 0.6, 0, 1], [0, 0.9, 0, 1]]``); ``height`` or ``mass`` in ``vary``
replaces the anthropometric draw. Everything else is the preset's (or the
``[subject]`` table's fixed value).

The sample becomes one zipped axis, the ``subject`` dimension of ``metrics.nc``,
whose sampled values are coordinates (``ds.where(ds.height > 1.8)``); it is
batched into the compiled program like any other axis (no recompile per
subject). The subjects' references are their own transparent reaches.
"""

import numpy as np

from absynth.sim import subject as subj
from absynth.study.config import models as models_lib
from absynth.study.config.schema import SCHEMA, ConfigError, is_int, is_number, unknown

POPULATION_KEYS = ("n", "seed", "preset", "sex", "vary", "behaviour", "models")
SEXES = ("both", "male", "female")
MAX_SUBJECTS = 100_000

# ANSUR II (Gordon et al. 2014, US Army Natick TR-15/007; 4082 men, 1986 women,
# 17-58 years), as collected in shared/MOTOR.md: stature mean and SD [m], body mass
# mean [kg], SD of ln(mass), stature-mass correlation (used for stature-ln(mass)).
# A military sample: a civilian or patient population is heavier and wider.
ANSUR_II = {
    "male": {"height": (1.756, 0.069), "mass": 85.5, "ln_mass_sd": 0.16, "r": 0.47},
    "female": {"height": (1.628, 0.064), "mass": 67.8, "ln_mass_sd": 0.16, "r": 0.53},
}
# Continuous scalar subject parameters a population may vary (not the 0/1 sex,
# the vectors, or what the plan needs fixed).
VARIABLE = tuple(
    name for name, info in subj.SUBJECT_INFO.items() if info.shape == () and name not in ("female",)
)
# Vector parameters vary component by component between two vectors, e.g. a synergy
# whose q2 coefficient ranges over 0.6-0.9: synergy = [[0, 0.6, 0, 1], [0, 0.9, 0, 1]].
VECTORS = tuple(name for name, info in subj.SUBJECT_INFO.items() if info.shape != ())

# The behaviour a population varies by default: each parameter is its preset's value
# times a factor drawn uniformly from [low, high] (a synergy: its coefficients but the
# last joint's, its ratio; a joint stiffness: every joint by one factor, a stiffer
# person is stiffer everywhere). Where the literature gives no spread between people,
# the range is assumed and says so.
BEHAVIOUR = {
    # assumed: the seed measured one person; +-20 % of its coupling ratio
    "synergy": (0.8, 1.2),
    # assumed: arm stiffness differs between people by tens of percent at one posture
    # (the ellipse sizes of Mussa-Ivaldi, Hogan & Bizzi 1985 differ so between subjects)
    "joint_stiffness": (0.7, 1.4),
    # assumed: as the intrinsic stiffness below the preset, at most 15 % above it: a light
    # subject's 57 ms hand reflex oscillated at 1.4 times the preset (208 N/m), people's
    # reflexes do not (absynth paper --subjects 8, 2026-12-21)
    "hand_stiffness": (0.7, 1.15),
    "synergy_stiffness": (0.5, 2.0),  # assumed: how hard one holds a habit, a factor of 2
    # assumed: from relaxed to twice its stiffness and viscosity (Gomi & Osu 1998 measured
    # several-fold rises with voluntary co-contraction; people reaching freely stay low)
    "co_contraction": (1.0, 2.0),
    # assumed: self-paced reaches of one length differ between people by ~+-20 %
    "movement_time": (0.8, 1.25),
    # assumed: fitted two-rate learning rates differ between people by about +-50 %
    "learning_rate_fast": (0.5, 1.5),
    "learning_rate_slow": (0.5, 1.5),
    "use_dependent_rate": (0.5, 1.5),  # assumed: as the error-based rates
}


def parse(raw, subject_table: dict) -> dict:
    """Validate ``subject.population``; ``{"n", "seed", "preset", "sex", "vary"}``."""
    where = "subject.population"
    if not isinstance(raw, dict):
        raise ConfigError(
            f"{where} = {raw!r}: a table, e.g. {{ n = 16, seed = 1, vary = "
            "{ synergy_stiffness = [0.8, 3.0] } }"
        )
    for key in raw:
        if key not in POPULATION_KEYS:
            raise ConfigError(unknown(f"{where}.{key}", [f"{where}.{k}" for k in POPULATION_KEYS]))
    n = raw.get("n")
    if not (is_int(n) and 1 <= n <= MAX_SUBJECTS):
        raise ConfigError(f"{where}.n = {n!r}: the number of subjects, in [1, {MAX_SUBJECTS}]")
    seed = raw.get("seed", 0)
    if not (is_int(seed) and 0 <= seed < 2**32):
        raise ConfigError(f"{where}.seed = {seed!r}: an integer in [0, 2^32)")
    preset = raw.get("preset", subject_table.get("preset", "healthy"))
    if preset not in subj.PRESETS:
        raise ConfigError(f"{where}.preset = {preset!r}: one of {', '.join(sorted(subj.PRESETS))}")
    if "preset" in subject_table and subject_table["preset"] != preset:
        raise ConfigError(
            f"{where}.preset = {preset!r} and subject.preset = {subject_table['preset']!r}: "
            "give the population's preset once"
        )
    sex = raw.get("sex", "both")
    if sex not in SEXES:
        raise ConfigError(f"{where}.sex = {sex!r}: one of {', '.join(SEXES)}")
    vary = raw.get("vary", {})
    if not isinstance(vary, dict):
        raise ConfigError(f"{where}.vary = {vary!r}: a table of parameter = range")
    ranges = {}
    for key, value in vary.items():
        full = f"{where}.vary.{key}"
        if key not in VARIABLE + VECTORS:
            raise ConfigError(unknown(full, VARIABLE + VECTORS, "parameter a population can vary"))
        if key in subject_table:
            raise ConfigError(
                f"{full}: subject.{key} is also given in [subject]; a population parameter "
                "is fixed or varied, not both"
            )
        if key in VECTORS:
            ranges[key] = _vector_range(full, SCHEMA["subject"][key], value)
        else:
            ranges[key] = _range(full, SCHEMA["subject"][key], value)
    if "sex" in subject_table:
        raise ConfigError(
            f"subject.sex with {where}: the population draws sex ({where}.sex = {sex!r})"
        )
    behaviour = raw.get("behaviour", True)
    if not isinstance(behaviour, bool):
        raise ConfigError(
            f"{where}.behaviour = {behaviour!r}: true (vary the behaviour too, the default) "
            "or false (anthropometry and vary alone)"
        )
    base = subj.PRESETS[preset]()._asdict()
    varied = {}
    if behaviour:
        for key, (low, high) in BEHAVIOUR.items():
            if key not in ranges and key not in subject_table:
                varied[key] = (low, high, np.asarray(base[key], float).tolist())
    drawn = None
    if "models" in raw:
        drawn = models_lib.parse(raw["models"])
        fixed = [k for k in subject_table if k in subj.SUBJECT_ASSUMPTIONS]
        if fixed:
            raise ConfigError(
                f"subject.{fixed[0]} with --models: the models draw it from its plausible "
                "range; give its range with --models-range, or drop --models"
            )
    return {
        "n": n,
        "seed": seed,
        "preset": preset,
        "sex": sex,
        "vary": ranges,
        "behaviour": varied,
        "models": drawn,
    }


def _range(where, spec, value):
    """``("uniform", low, high)`` or ``("normal", mean, sd)``, inside the parameter's range."""
    allowed = f"[low, high] or {{ normal = [mean, sd] }} within {spec.allowed()}"
    if isinstance(value, list):
        ok = len(value) == 2 and all(is_number(v) for v in value) and value[0] <= value[1]
        if not ok or value[0] < spec.low or value[1] > spec.high:
            raise ConfigError(f"{where} = {value!r}: {allowed}")
        return ("uniform", float(value[0]), float(value[1]))
    if isinstance(value, dict) and set(value) == {"normal"}:
        v = value["normal"]
        ok = isinstance(v, list) and len(v) == 2 and all(is_number(x) for x in v) and v[1] >= 0
        if not ok or not spec.low <= v[0] <= spec.high:
            raise ConfigError(f"{where} = {value!r}: {allowed} (sd >= 0, the mean inside)")
        return ("normal", float(v[0]), float(v[1]))
    raise ConfigError(f"{where} = {value!r}: {allowed}")


def _vector_range(where, spec, value):
    """``("vector", low, high)``: each component uniform between two vectors."""
    n = spec.shape[0]
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, list) and len(v) == n and all(is_number(x) for x in v) for v in value)
    )
    if ok:
        lo, hi = (np.asarray(v, float) for v in value)
        ok = bool(np.all(lo <= hi) and np.all(lo >= spec.low) and np.all(hi <= spec.high))
    if not ok:
        raise ConfigError(
            f"{where} = {value!r}: [low, high], two vectors of {n} numbers, low <= high "
            f"component by component, within [{spec.low:g}, {spec.high:g}]"
        )
    return ("vector", lo.tolist(), hi.tolist())


def sample(pop: dict) -> dict:
    """``{"subject.<name>": list of n values}``: the population's subjects, reproducibly.

    Subject ``i`` is drawn from its own generator, ``default_rng([seed, i])``, in a
    fixed order (sex, anthropometry, then the varied keys sorted by name): the
    first 8 subjects of a population of 256 are the population of 8 with the same
    seed, and adding a key to ``vary`` changes no subject's anthropometry.

    With ``models`` (``--models N``): (1 + N) x n lanes, model-major (lane ``j n + i``
    is subject ``i`` in model ``j``, model 0 the defaults), each model's drawn
    assumptions (``models.draw``) as ``subject.*`` and ``plant.*`` keys. Every model has
    the same n subjects, whose behaviour factors multiply the model's values; one
    subject per model is the preset's own body and behaviour.
    """
    if pop.get("models"):
        return _sample_models(pop)
    n, keys = pop["n"], sorted(pop["vary"])
    behaviour = pop.get("behaviour", {})
    draws = {k: np.empty(n) for k in ("height", "mass", *keys) if k not in VECTORS}
    draws |= {k: np.empty((n, len(pop["vary"][k][1]))) for k in keys if k in VECTORS}
    draws |= {k: np.empty((n,) + np.shape(b[2])) for k, b in behaviour.items()}
    female = np.zeros(n, bool)
    for i in range(n):
        rng = np.random.default_rng([pop["seed"], i])
        u = rng.random()
        female[i] = pop["sex"] == "female" or (pop["sex"] == "both" and u < 0.5)
        t = ANSUR_II["female" if female[i] else "male"]
        z1, z2 = rng.standard_normal(2)
        mu_h, sd_h = t["height"]
        s = t["ln_mass_sd"]
        mu_m = np.log(t["mass"]) - s**2 / 2  # so that the mean mass is the table's
        draws["height"][i] = mu_h + sd_h * z1
        draws["mass"][i] = np.exp(mu_m + s * (t["r"] * z1 + np.sqrt(1 - t["r"] ** 2) * z2))
        for key in keys:
            kind, a, b = pop["vary"][key]
            if kind == "vector":
                draws[key][i] = rng.uniform(a, b)  # a == b components stay as given
            else:
                draws[key][i] = rng.uniform(a, b) if kind == "uniform" else rng.normal(a, b)
        for key in sorted(behaviour):  # after the rest: adding behaviour moves nothing else
            low, high, value = behaviour[key]
            draws[key][i] = scaled(key, np.asarray(value, float), rng.uniform(low, high))
    out = {"subject.sex": ["female" if f else "male" for f in female]}
    return out | {f"subject.{k}": _clip(k, v).tolist() for k, v in draws.items()}


def model_draws(pop: dict) -> tuple:
    """``models.draw`` of a population with ``models``: ``(factors, X, values)``, model 0
    the defaults'; a parameter the population varies is not drawn."""
    return models_lib.draw(pop["models"], pop["preset"], exclude=tuple(pop["vary"]))


def _sample_models(pop: dict) -> dict:
    n = pop["n"]
    _, X, drawn = model_draws(pop)
    n_models = len(X)  # the default model and the draws
    if n == 1:  # the preset's person in each model
        base = subj.PRESETS[pop["preset"]]()
        people = {"subject.sex": ["female" if float(base.female) else "male"]}
        people |= {f"subject.{k}": [float(getattr(base, k))] for k in ("height", "mass")}
        behaviour = {}
    else:
        people = sample(dict(pop, models=None, behaviour={}))
        behaviour = pop.get("behaviour", {})
    out = {k: [v for _ in range(n_models) for v in vals] for k, vals in people.items()}
    for key, per_model in drawn.items():
        name = key.split(".")[1]
        lanes = np.repeat(np.asarray(per_model, float), n, axis=0)
        if name in behaviour:
            low, high = behaviour[name][:2]
            factors = np.array(
                [np.random.default_rng([pop["seed"], i, 0xBE]).uniform(low, high) for i in range(n)]
            )
            lanes = np.stack([scaled(name, v, factors[i % n]) for i, v in enumerate(lanes)])
        out[key] = (_clip(name, lanes) if key.startswith("subject.") else lanes).tolist()
    return out


def scaled(key, value, factor):
    """A preset's behavioural ``value`` scaled by ``factor`` (``BEHAVIOUR``'s rule)."""
    if key != "synergy":
        return value * factor
    last = np.flatnonzero(value)[-1]  # the ratio: every coefficient but the last joint's
    out = value * factor
    out[last] = value[last]
    return out


def _clip(key, values):
    info = subj.SUBJECT_INFO[key]
    return np.clip(values, info.low, info.high)

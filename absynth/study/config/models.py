"""Plausible models: ``--models N`` draws the model's assumed constants from their ranges.

A population (``population.py``) varies people inside one model. A *model* here is one
setting of everything the model assumes rather than measures: each lane-settable
assumption of ``absynth assumptions`` (the subject's ``SUBJECT_ASSUMPTIONS``, the
plant's ``PLANT_ASSUMPTIONS``) drawn from its plausible range. Each model is a lane
(``M`` lanes with ``--subjects M``) of the one compiled program, so N models cost one
compile. What is not drawn: the subject model's and the learning rules' module
constants, and ABLE's link masses (they are compiled into the program, not a lane's
values); they stay at their defaults and ``absynth assumptions`` lists them.

The design is low-discrepancy: the first N points of Sobol's sequence in the unit
cube of the D drawn assumptions, Owen-scrambled from ``--models-seed`` (Owen 1998;
scipy's generator, the one SALib's Sobol' sampler uses: another seed is another
design of equal quality, and scrambling breaks the unscrambled sequence's
coincidences between dimensions at small N), then mapped onto each range: uniformly
for a value, a factor of the preset's value for a ``factor`` range (a vector: every
entry by one factor; a synergy: its ratio, as ``population.scaled``). A power of 2
is a (t, m, s)-net: every eighth of a range holds an eighth of 64 draws, say.

The ranges are the healthy preset's. Another preset keeps its own values and the
healthy ranges' relative widths: a range is scaled by the preset's value over the
healthy one's where the healthy value is not 0 (the patient's slower reach is
uncertain by the same share as the healthy one's).

With ``--subjects M`` every model runs the same M subjects (the population's draw of
stature, mass, sex and behaviour factors, the same in every model, so models differ
only by the model): a behaviour factor multiplies the model's value, and a parameter
the population varies (``vary``) is the subjects', not drawn by the model.
"""

import numpy as np

from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.study.config.schema import ConfigError, is_int, is_number, unknown

MAX_MODELS = 4096
MODEL_KEYS = ("n", "seed", "ranges", "design")
# The draws: the Sobol' sequence (N models, first-order indices), or Saltelli's scheme
# (N rounded down to n (D + 2), n a power of 2: first-order and total indices).
DESIGNS = ("sobol", "saltelli")


def parse(raw) -> dict:
    """Validate ``subject.population.models``: ``{"n": N, "seed": S, "ranges": {key:
    (low, high)}}`` (``ranges``: plausible ranges given instead of the defaults')."""
    where = "subject.population.models"
    if not isinstance(raw, dict) or set(raw) - set(MODEL_KEYS):
        raise ConfigError(
            f"{where} = {raw!r}: a table {{ n = N, seed = S, ranges = {{ ... }} }} (what "
            "--models N, --models-seed S and --models-range KEY=LOW,HIGH set)"
        )
    n, seed = raw.get("n"), raw.get("seed", 0)
    if not (is_int(n) and 2 <= n <= MAX_MODELS):
        raise ConfigError(
            f"--models {n!r}: the number of plausible models, in [2, {MAX_MODELS}] (their "
            "statistics are across models)"
        )
    if not (is_int(seed) and 0 <= seed < 2**32):
        raise ConfigError(f"--models-seed {seed!r}: an integer in [0, 2^32)")
    ranges = raw.get("ranges", {})
    known = [f["key"] for f in factors()]
    if not isinstance(ranges, dict):
        raise ConfigError(f"{where}.ranges = {ranges!r}: a table of key = [low, high]")
    out = {}
    for key, value in ranges.items():
        if key not in known:
            raise ConfigError(unknown(f"--models-range {key}", known, "drawn assumption"))
        ok = isinstance(value, (list, tuple)) and len(value) == 2
        ok = ok and all(is_number(v) for v in value)
        if not ok:
            raise ConfigError(f"--models-range {key}={value!r}: LOW,HIGH, two numbers")
        out[key] = (float(value[0]), float(value[1]))
    check_ranges([f | {"low": out[f["key"]][0], "high": out[f["key"]][1]}
                  for f in factors() if f["key"] in out])  # fmt: skip
    design = raw.get("design", "sobol")
    if design not in DESIGNS:
        raise ConfigError(f"--models-design {design!r}: one of {', '.join(DESIGNS)}")
    if design == "saltelli":
        saltelli_base(n, len(known))
    return {"n": int(n), "seed": int(seed), "ranges": out, "design": design}


def saltelli_base(n: int, dims: int) -> int:
    """Saltelli's base sample for about ``n`` models of ``dims`` assumptions: the largest
    power of 2 with base (dims + 2) <= n."""
    if n < dims + 2:
        raise ConfigError(
            f"--models {n} --models-design saltelli: Saltelli's scheme needs at least "
            f"{dims + 2} models (D + 2 for D = {dims} drawn assumptions), a multiple of it "
            "by a power of 2 (e.g. "
            + ", ".join(str(b * (dims + 2)) for b in (1, 2, 4, 8, 16))
            + "); or the Sobol' sequence (--models-design sobol) with any N >= 2"
        )
    return 2 ** int(np.floor(np.log2(n // (dims + 2))))


def factors(preset: str = "healthy", exclude=(), ranges=None) -> list:
    """The drawn assumptions, in a fixed order: ``{"key", "low", "high", "factor",
    "default", "unit", "provenance"}`` each (a factor's range multiplies ``default``).
    ``exclude``: subject parameters a population varies instead; ``ranges``: ``{key:
    (low, high)}`` given in place of the defaults' (as given, for any preset)."""
    healthy, own = subj.healthy(), subj.PRESETS[preset]()
    plant = plant_lib.build_plant().defaults
    out = []
    tables = (
        ("subject", subj.SUBJECT_ASSUMPTIONS, subj.SUBJECT_INFO),
        ("plant", plant_lib.PLANT_ASSUMPTIONS, plant_lib.PLANT_INFO),
    )
    for section, table, info in tables:
        for name, a in table.items():
            if section == "subject" and name in exclude:
                continue
            default = np.asarray(getattr(own if section == "subject" else plant, name), float)
            low, high = a.low, a.high
            if section == "subject" and not a.factor:
                base = float(np.asarray(getattr(healthy, name), float))
                if base != 0.0:
                    scale = float(default) / base
                    low, high = sorted((low * scale, high * scale))
                low, high = max(low, info[name].low), min(high, info[name].high)
            given = (ranges or {}).get(f"{section}.{name}")
            if given is not None:
                low, high = given
            out.append(
                {
                    "key": f"{section}.{name}",
                    "low": float(low),
                    "high": float(high),
                    "factor": a.factor,
                    "default": default,
                    "unit": "x" if a.factor else info[name].unit,
                    "provenance": "given: --models-range" if given else a.provenance,
                }
            )
    return out


def design(n: int, seed: int, dims: int, kind: str = "sobol") -> np.ndarray:
    """Points of the unit cube, one row per model: Sobol's sequence, Owen-scrambled by a
    seed (scipy's generator, which SALib's own Sobol' sampler draws from; n rows); or
    Saltelli's scheme, SALib's sample for Sobol' indices (``saltelli_base`` (dims + 2)
    rows)."""
    if kind == "saltelli":
        import warnings

        from SALib.sample import sobol as saltelli

        unit = {"num_vars": dims, "names": [f"x{j}" for j in range(dims)],
                "bounds": [[0.0, 1.0]] * dims}  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its power-of-2 notice: the base is one
            return saltelli.sample(
                unit, saltelli_base(n, dims), calc_second_order=False, scramble=True, seed=seed
            )
    import warnings

    from scipy.stats import qmc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its balance notice for an n not a power of 2
        return qmc.Sobol(dims, scramble=True, seed=np.random.default_rng([seed, 0x5EED])).random(n)


def draw(models: dict, preset: str = "healthy", exclude=()) -> tuple:
    """``(factors, X, values)``: the drawn assumptions, ``X`` (1 + draws, D) each model's
    number per assumption (a factor's multiplier, else the value) and ``values``
    ``{key: (1 + draws, ...) the model's parameter value}``; model 0 is the defaults'."""
    table = factors(preset, exclude, models.get("ranges"))
    U = design(models["n"], models["seed"], len(table), models.get("design", "sobol"))
    lows = np.array([f["low"] for f in table])
    highs = np.array([f["high"] for f in table])
    default = np.array([1.0 if f["factor"] else float(f["default"]) for f in table])
    X = np.concatenate([default[None], lows + U * (highs - lows)])
    values = {}
    for j, f in enumerate(table):
        if not f["factor"]:
            values[f["key"]] = X[:, j].copy()
        elif f["key"] == "subject.synergy":
            values[f["key"]] = np.stack([scaled_synergy(f["default"], x) for x in X[:, j]])
        else:
            per_model = X[:, j].reshape((-1,) + (1,) * f["default"].ndim)
            values[f["key"]] = per_model * f["default"]
    return table, X, values


def scaled_synergy(synergy, factor):
    """A synergy's ratio times ``factor``: every coefficient but the last joint's."""
    last = np.flatnonzero(synergy)[-1]
    out = np.asarray(synergy, float) * factor
    out[last] = synergy[last]
    return out


def check_ranges(table):
    """Refuse a range that is empty, not finite, or (a value) outside what its parameter
    allows, naming the assumption."""
    infos = {"subject": subj.SUBJECT_INFO, "plant": plant_lib.PLANT_INFO}
    for f in table:
        low, high = f["low"], f["high"]
        section, _, name = f["key"].partition(".")
        info = infos[section][name]
        if not (np.isfinite(low) and np.isfinite(high) and low <= high):
            raise ConfigError(
                f"{f['key']}: plausible range [{low}, {high}] must be two finite numbers, "
                "low <= high"
            )
        if f["factor"]:
            if low <= 0:
                raise ConfigError(f"{f['key']}: a factor's range [{low}, {high}] must be > 0")
        elif low < info.low or high > info.high:
            raise ConfigError(
                f"{f['key']}: plausible range [{low}, {high}] outside what the parameter "
                f"allows, [{info.low}, {info.high}] {info.unit}"
            )

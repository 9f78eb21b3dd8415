"""An experiment file as the sweep spec its blocks run on: one subject (``protocol_spec``)
or a population (``population_spec``), the seed's own (``seed_experiment``), and which
blocks release a field (``releases``)."""

from absynth.study.config import experiment_file, sweep_file
from absynth.study.config.schema import ConfigError


def resolve_protocol(raw, overrides, runs_on, allowed_axes=()):
    """A protocol's spec from its raw tables and ``--set`` overrides, validated.

    The blocks set the controller, so no override may; no axis but ``allowed_axes``
    (a population's ``subject``); one target (a block's others come per trial).
    ``runs_on`` says what the protocol runs on, for the message that refuses an axis.
    """
    for item in overrides:
        if item.strip().startswith("controller."):
            raise ConfigError(
                f"--set {item!r}: the protocol's blocks set the "
                "controller; override subject., plant., sim., run. or blocks.NAME.KEY"
            )
    spec = sweep_file.resolve(sweep_file.apply_overrides(raw, overrides))
    others = [a for a in spec.axes if a.dim not in allowed_axes]
    if others:
        raise ConfigError(
            f"{others[0].keys[0]}: the protocol runs {runs_on}; give fixed values, not axes"
        )
    if len(spec.targets) != 1:
        raise ConfigError("targets: the protocol's lane starts at one target")
    return spec


def protocol_spec(exp, subjects=None, seed=None, runs_on="one subject"):
    """The experiment's population (one subject, or ``subjects``) as a validated spec."""
    raw = experiment_file.spec_raw(exp, subjects, seed)
    allowed = ("subject",) if subjects is not None else ()
    return resolve_protocol(raw, (), runs_on, allowed_axes=allowed)


def check_trial_counts(familiarisation, washout):
    """Refuse practice and wash-out lengths that are no protocol."""
    if (familiarisation is not None and familiarisation < 0) or (
        washout is not None and washout < 1
    ):
        raise ConfigError(
            f"familiarisation = {familiarisation}, washout = {washout}: familiarisation "
            "is a whole number >= 0, washout >= 1"
        )


def seed_experiment(subject_name, overrides=(), familiarisation=None, washout=None):
    """``absynth paper``'s experiment: the seed's file for the preset, with its flags as
    the overrides they stand for (so config.toml records them).

    ``washout`` None: as long as a mode's block (its practice and pointings), so one
    compiled program serves every block.
    """
    check_trial_counts(familiarisation, washout)
    path = experiment_file.seed(subject_name)
    extra = [] if familiarisation is None else [f"experiment.familiarisation={familiarisation}"]
    exp = experiment_file.load(path, list(overrides) + extra)
    if washout is None:
        washout = exp.paired[0].familiarisation + exp.raw["run"].get("repetitions", 1)
    extra += [
        f"blocks.{b.name}.trials={washout}"
        for b in exp.blocks
        if b.name in releases(exp) and not b.paired
    ]
    return experiment_file.load(path, list(overrides) + extra)


def releases(exp) -> list:
    """The transparent blocks that follow a field: where an after-effect is measured."""
    out, seen_field = [], False
    for b in exp.blocks:
        seen_field |= b.k > 0
        if seen_field and b.k == 0:
            out.append(b.name)
    return out


def preset_of(exp) -> str:
    subject = exp.raw.get("subject", {})
    return subject.get("preset", subject.get("population", {}).get("preset", "healthy"))


# What varies between the simulated subjects by default, besides sex, stature and
# mass (ANSUR II, study/population.py): the reflex delay over the long-latency
# range the subject's default sits in (30-60 ms; Pruszynski & Scott 2012).
DEFAULT_VARY = {"feedback_delay": [0.03, 0.06]}


POPULATION_SEED = 1


def population_spec(exp, n_subjects, seed=POPULATION_SEED, models=None):
    """The experiment's population as a spec: one ``subject`` axis, one target. With
    ``models`` (``--models``), that axis holds every model's ``n_subjects`` (one: the
    preset's person, varied by nothing but the model)."""
    raw = experiment_file.spec_raw(exp, n_subjects, seed)
    population = raw["subject"]["population"]
    if models:
        population["models"] = dict(models)
    if not models or n_subjects > 1:
        population.setdefault("vary", dict(DEFAULT_VARY))
    return resolve_protocol(raw, (), "one target on the population", allowed_axes=("subject",))

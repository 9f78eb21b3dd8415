"""An experiment file run on one simulated subject: ``absynth experiment``, ``absynth paper``.

``run_experiment`` runs the blocks of an ``absynth.study.experiment.Experiment``
in order on one subject who learns across every trial: each paired block's
practice trials, then its recorded pointings on the noise seeds every paired
block shares; each block of trials whole, on seeds of its own; rests in
between. The first block (transparent) identifies the subject's coupling:
pairwise regressions, the most linear pair kept as the seed did, PCA, and the
limits of both (``identify.limits``, ``identify.null_regression``). Blocks whose
C is "identified" or "pca" impose what it found. Then every claim of the file
is tested (``absynth.study.analysis.claims``) into ``claims.md``.

``run`` is ``absynth paper``: the seed's protocol, ``experiments/crocher_seed.toml``
(``crocher_patient.toml`` for the patient preset, whose modes 3 and 4 impose the
healthy coupling C = [0 0.75 0 1] instead, the correction a therapist would ask for).
"""

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from absynth.sim import batch, controller, learning, metrics
from absynth.sim import plant as plant_lib
from absynth.sim import protocol as trials_lib
from absynth.store import datasets, rundir
from absynth.study.analysis import (
    checks,
    claims,
    claims_text,
    identify,
    reachability,
    stats,
    variability,
)
from absynth.study.config import experiment_file, grid, sweep_file
from absynth.study.config.schema import ConfigError
from absynth.study.config.sweep_file import sim_config

HEALTHY_C = claims.HEALTHY_C
# A transparent block's C acts on nothing (k = 0); the identifying block runs with this
# one, its residual recomputed against the identified C afterwards.
PLACEHOLDER_C = HEALTHY_C
BOOTSTRAP = 999  # resamples of the pointings for identification's limits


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


def timings(engine, simulated_s, t_start) -> dict:
    """The manifest's timings of a protocol run: compiling, simulating, end to end."""
    compile_s = sum(engine.compile_s.values())
    return {
        "compile_s": engine.compile_s,
        "run_s": simulated_s - compile_s,
        "wall_s": time.perf_counter() - t_start,
    }


# Seed offsets of the unrecorded trials, apart from the recorded pointings' seeds.
_PRACTICE_SEEDS = 1_000_003


def cycle(points, n):
    """(n, 3): ``points`` in order, cycled."""
    points = np.asarray(points, float).reshape(-1, 3)
    return points[np.arange(n) % len(points)]


class Blocks:
    """An experiment's blocks run in order on a set of lanes, the learnt state carried.

    Each lane is one subject whose trials are ordered. A paired block's practice
    trials (on seeds of their own, one set per block) precede its recorded
    pointings (on ``recorded_seeds``, paired across blocks); a block of trials
    records every trial, on seeds of its own. ``self.blocks`` keeps ``(name, first
    recorded trial, C, per-trial outputs, targets (T, 3))`` for the learning
    curves, lanes leading.
    """

    def __init__(self, engine, sc, axes, recorded_seeds, lanes, pointing_targets):
        self.engine, self.sc, self.axes = engine, sc, axes
        self.recorded_seeds = recorded_seeds
        self.pointing_targets = np.asarray(pointing_targets, float)
        self.learner = learning.naive_host(lanes)
        self.blocks = []

    def run(self, block, C, targets=None, sc=None, recorded_C=None):
        """One ``experiment.Block`` in the field ``C`` (None: the lanes' own
        ``sc.field.C``, ``recorded_C`` then says what it was); ``targets`` the set of a
        block of trials (None: the pointings').

        Returns the recorded trials' outcome, lanes leading: (lanes, trials, ...).
        """
        if block.rest:
            self.learner = learning.rest(self.learner, self.sc.subject, block.rest)
        paired = block.paired
        practice = block.familiarisation if paired else block.trials
        recorded = len(self.recorded_seeds) if paired else 0
        offsets = np.concatenate(
            [
                _PRACTICE_SEEDS * (len(self.blocks) + 1) + np.arange(practice),
                self.recorded_seeds[:recorded],
            ]
        )
        T = practice + recorded
        if paired:
            where = np.concatenate(
                [cycle(self.pointing_targets, practice), cycle(self.pointing_targets, recorded)]
            )
        else:
            where = cycle(self.pointing_targets if targets is None else targets, T)
        # One target, the lane's own: the rows leave it (the programs of one target).
        one = len(self.pointing_targets) == 1 and targets is None
        rows = trials_lib.block(
            T,
            k=block.k,
            eps=block.eps,
            C=C,
            seed_offsets=offsets,
            targets=None if one else where,
        )
        sc = self.sc if sc is None else sc
        self.learner, out = self.engine.run_trials("outcome", sc, self.axes, rows, self.learner)
        first = practice if paired else 0
        kept = C if recorded_C is None else recorded_C
        self.blocks.append((block.name, first, kept, out, where))
        return jax.tree_util.tree_map(lambda x: x[:, first:], out["outcome"])


def resolve_C(block, found):
    """A block's C: its matrix, the identified or PCA one, or an earlier block's.

    ``found``: name -> C of what is known so far ("identified", "pca", the blocks run).
    """
    return found[block.C] if isinstance(block.C, str) else np.asarray(block.C, float)


def run(
    subject_name,
    run_dir: Path,
    overrides=(),
    stream=None,
    familiarisation: int | None = None,
    washout: int | None = None,
) -> Path:
    """``absynth paper``: the seed's experiment for the preset into ``run_dir``."""
    exp = seed_experiment(subject_name, overrides, familiarisation, washout)
    return run_experiment(exp, run_dir, stream)


def run_experiment(exp, run_dir: Path, stream=None) -> Path:
    """Run an experiment on one subject into ``run_dir``."""
    stream = sys.stderr if stream is None else stream  # the one at call time
    spec = protocol_spec(exp)
    run_dir = Path(run_dir)
    rundir.check_run_dir(run_dir, resume=False, resumable=False)
    p = plant_lib.build_plant(dt=spec.sim["dt"])
    cfg = sim_config(spec)
    plan = grid.make_plan(spec)
    sc, axes = plan.scenarios(np.arange(plan.n_points), p)
    check_block_gains(exp, plan, spec.sim["dt"])
    n = plan.n_points
    subject_name = _preset(exp)
    manifest = rundir.start(
        run_dir,
        "experiment",
        name=spec.name,
        seed=spec.run["seed"],
        config_hash=spec.config_hash(),
        config=exp.effective,
        subject=subject_name,
        pointings_per_mode=n,
        experiment=exp.name,
        experiment_file=experiment_file.shown(exp.path),
    )

    engine = batch.Engine(p, cfg, jax.devices()[:1], log=None)
    # One subject, one lane: its pointings are ordered trials, the learnt state carried.
    lane_sc, lane_axes = batch.with_field(
        batch.rows(sc, axes, [0]), axes, controller.transparent(PLACEHOLDER_C)
    )
    lane_sc = lane_sc._replace(seed=np.zeros_like(lane_sc.seed))
    lane = Blocks(
        engine,
        lane_sc,
        lane_axes,
        plan.seeds[:n],
        lanes=1,
        pointing_targets=exp.target_sets["points"],
    )

    def one(out):  # the one lane: (pointings, ...)
        return jax.tree_util.tree_map(lambda x: x[0], out)

    print(
        f"{exp.name}: {len(exp.blocks)} blocks on one {subject_name} subject, {n} pointings "
        "per paired block",
        file=stream,
    )
    t_start = time.perf_counter()
    first = exp.blocks[0]
    outs = {first.name: one(lane.run(first, PLACEHOLDER_C))}
    sums1 = outs[first.name].sums
    cov1 = metrics.velocity_covariance(metrics.pooled(sums1))
    pairs = identify.pairwise(cov1)
    best = identify.most_linear_pair(cov1)
    pca_C, pca_unexplained = identify.pca_constraint(cov1, rows=1)
    found = {"identified": np.asarray([best["C"]], float), "pca": np.asarray(pca_C, float)}
    found[first.name] = found["identified"]
    print(f"  {first.name} done", file=stream)
    for b in exp.blocks[1:]:
        C = resolve_C(b, found)
        found[b.name] = C
        targets = exp.target_sets[b.targets] if b.targets else None
        out = lane.run(b, C, targets)
        if b.paired:
            outs[b.name] = one(out)
        print(f"  {b.name} done", file=stream)
    simulated_s = time.perf_counter() - t_start
    protocol = [(b.name, b.description, b.k, b.eps, found[b.name].tolist()) for b in exp.paired]
    ref = outs[first.name]
    values = {}
    for name, _, _, _, C in protocol:
        values[name] = engine.score(outs[name], ref.hand, ref.sums.qdot_outer)
        # Every block's residual against its own C; the identifying block's against the
        # identified one (it ran with no field: the residual is recomputed from its sums).
        values[name]["constraint_residual"] = metrics.constraint_residual_of(C, outs[name].sums)
    ds = dataset(protocol, values, plan, spec)
    rundir.atomic_write_bytes(run_dir / "metrics.nc", datasets.to_netcdf(ds))
    tr = traces(protocol, outs, cfg, p.dt)
    rundir.atomic_write_bytes(run_dir / "traces.nc", datasets.to_netcdf(tr))
    covs = {m: metrics.velocity_covariance(metrics.pooled(outs[m].sums)) for m, *_ in protocol}
    per_pointing = {m: metrics.velocity_covariance(outs[m].sums) for m, *_ in protocol}
    # The structure of the variability across the pointings; the interval for the
    # identifying block only.
    arm = reachability.ArmKinematics(plan.subjects()[0])
    ucm = {
        m: variability.ucm(
            arm,
            variability.reach_postures(outs[m], cfg, p.dt),
            resamples=999 * (m == first.name),
        )
        for m, *_ in protocol
    }
    limits = identify.limits(sums1, resamples=BOOTSTRAP)
    limits["null_regression"] = null_regression_of(arm, outs[first.name], cfg, p.dt)
    ident = {
        "pairwise_mode_1": pairs,
        "most_linear_pair": best,
        "pca_C": np.asarray(pca_C).tolist(),
        "pca_unexplained_share": pca_unexplained,
        "limits": limits,
        "pairwise_by_mode": {m: identify.pairwise(c) for m, c in covs.items()},
        "ucm_by_mode": ucm,
        "ucm_phases": variability.PHASES.tolist(),  # shares of each pointing's planned duration
    }
    rundir.atomic_write_json(run_dir / "identification.json", ident)
    blocks = [(name, f, C, one(out), tg) for name, f, C, out, tg in lane.blocks]
    scores = score_blocks(
        lane.blocks,
        engine,
        ref.hand[None],
        ref.sums.qdot_outer[None],
        cycle(exp.target_sets["points"], n),
    )[0]
    imposed_C = found[exp.imposed]
    curves = learning_curves(blocks, imposed_C, subject_name, scores)
    rundir.atomic_write_bytes(run_dir / "learning.nc", datasets.to_netcdf(curves))
    geometry = protocol_geometry(plan, outs[first.name], imposed_C)
    data = claims.Protocol(
        modes=protocol,
        values=values,
        covs=covs,
        per_pointing=per_pointing,
        identified=best,
        built_in=np.asarray(geometry["built_in_synergy"]),
        residual_of={
            (m, b.name): metrics.constraint_residual_of(found[b.name], outs[m].sums)
            for m, *_ in protocol
            for b in exp.blocks
        },
        subject=subject_name,
        imposed=exp.imposed,
        identifiability=geometry["built_in_identifiability"],
        ucm={m: u["reach"] for m, u in ucm.items()},
        curves=curves,
        target_sets=exp.target_sets,
    )
    table = claims.claims(data, exp.claims)
    text = claims_text.claims_markdown(table, data, ident, n, geometry, exp)
    predictions = learning_predictions(curves, imposed_C, first.name, releases(exp))
    text += claims_text.learning_markdown(predictions, exp)
    if subject_name == "patient":
        text += claims_text.patient_predictions(protocol, values, covs, outs)
    rundir.atomic_write_text(run_dir / "claims.md", text)
    manifest.update(
        status="complete",
        identified_C=found["identified"].tolist(),
        pca_C=np.asarray(pca_C).tolist(),
        geometry=geometry,
        verdicts={c["claim"]: c["verdict"] for c in table},
        kinds={c["claim"]: c["kind"] for c in table},
        summary=claims.summary_line(table),
        familiarisation=exp.paired[0].familiarisation,
        washout=next((b.trials for b in exp.blocks if not b.paired), None),
        learning=predictions,
    )
    manifest["timings"] = timings(engine, simulated_s, t_start)
    rundir.write_manifest(run_dir, manifest)
    print(text, file=stream)
    return run_dir


def check_block_gains(exp, plan, dt):
    """Every block's gain against the explicit field's stable bound, for every C a block
    gives (an identified C is near the subject's own synergy: that stands for it)."""
    Cs = [b.C for b in exp.blocks if not isinstance(b.C, str)]
    Cs += [[np.asarray(s.synergy, float).tolist()] for s in plan.subjects()[:1]]
    top = max(exp.blocks, key=lambda b: b.k)
    grid.check_gains(plan.subjects(), [top.k], Cs, dt, where=f"blocks.{top.name}.k")


def releases(exp) -> list:
    """The transparent blocks that follow a field: where an after-effect is measured."""
    out, seen_field = [], False
    for b in exp.blocks:
        seen_field |= b.k > 0
        if seen_field and b.k == 0:
            out.append(b.name)
    return out


def _preset(exp) -> str:
    subject = exp.raw.get("subject", {})
    return subject.get("preset", subject.get("population", {}).get("preset", "healthy"))


def null_regression_of(arm, outcome, cfg, dt):
    """``identify.null_regression`` on the recorded pointings' traces (their reach)."""
    q, qdot = np.asarray(outcome.trace.arm_q), np.asarray(outcome.trace.arm_qdot)
    t = np.arange(q.shape[1]) * cfg.decimation * dt
    mask = t[None, :] <= np.asarray(outcome.reach_window, float)[:, None]
    return identify.null_regression(arm, q, qdot, mask, resamples=BOOTSTRAP)


def learning_curves(blocks, imposed_C, subject_name, scores):
    """Per trial, every block in order: what was learnt and what a lab would plot.

    ``blocks`` of one lane, (T, ...) each; ``scores`` their metrics from
    ``score_blocks``: the hand deviation is against the mean transparent reach of
    mode 1's recorded pointings (the practice trials have no paired transparent reach).
    """
    import xarray as xr

    cols = {
        k: []
        for k in (
            "learnt",
            "felt",
            "residual_own",
            "residual_imposed",
            "shift_toward_C",
            "cuff_force",
            "subject_effort",
            "hand_path_dev_rms",
            "plan_dev_rms",
            "movement_time",
            "diverged",
        )
    }
    block_of, recorded, within, targets = [], [], [], []
    for (name, first_recorded, C, out, where), m in zip(blocks, scores, strict=True):
        o = out["outcome"]
        T = len(out["learnt"])
        cols["learnt"].append(out["learnt"])
        cols["felt"].append(out["felt"])
        cols["residual_own"].append(metrics.constraint_residual_of(C, o.sums))
        cols["residual_imposed"].append(metrics.constraint_residual_of(imposed_C, o.sums))
        cols["cuff_force"].append(m["cuff_force_upper"] + m["cuff_force_wrist"])
        # against the mean mode-1 reach, toward the block's own C (wash-out: mode 3's)
        cols["shift_toward_C"].append(m["shift_toward_C"])
        for k in ("subject_effort", "hand_path_dev_rms", "plan_dev_rms", "movement_time"):
            cols[k].append(m[k])
        cols["diverged"].append(m["diverged"])
        block_of += [name] * T
        recorded += [t >= first_recorded for t in range(T)]
        within += list(range(T))
        targets.append(np.asarray(where, float))
    data = {k: ("trial", np.concatenate(v)) for k, v in cols.items()}
    # Units of the columns that are not metrics of their own name (metrics.METRICS).
    units = {
        "learnt": "N m",
        "felt": "N m",
        "residual_own": "-",
        "residual_imposed": "-",
        "shift_toward_C": "-",
        "cuff_force": "N",
    }
    units |= {k: metrics.METRICS[k].unit for k in cols if k not in units}
    ds = xr.Dataset(
        data,
        coords={
            "trial": np.arange(len(block_of)),
            "block": ("trial", np.array(block_of)),
            "recorded": ("trial", np.array(recorded)),
            "trial_in_block": ("trial", np.array(within)),
            "target": (("trial", "xyz"), np.concatenate(targets)),
        },
        attrs={
            "title": f"absynth paper learning curves, {subject_name}",
            "imposed_C": json.dumps(np.asarray(imposed_C, float).tolist()),
        },
    )
    for k, u in units.items():
        ds[k].attrs["units"] = u
    ds["learnt"].attrs["description"] = (
        "interaction the subject expected along its redundant direction (two-rate learner)"
    )
    ds["felt"].attrs["description"] = "the unexpected interaction it felt there, f_hat"
    ds["residual_own"].attrs["description"] = "constraint residual of the block's own C"
    ds["residual_imposed"].attrs["description"] = "constraint residual of the imposed block's C"
    ds["target"].attrs["units"] = "m"
    return ds


def score_blocks(blocks, engine, reference_hand, reference_qdot_outer, reference_targets):
    """Every block's metrics, per lane, in one ``engine.score`` call per block.

    Args:
      blocks: ``(name, first recorded trial, C, out, targets)``, ``out["outcome"]``
        lanes leading (lanes, T, ...), as ``Blocks.blocks`` keeps them.
      reference_hand: (lanes, pointings, S, 3) each lane's transparent reaches; a
        block's trials are scored against their lane's mean path to the same target.
      reference_qdot_outer: (lanes, pointings, 4, 4) their joint velocities' second
        moments (the shift of the coordination: against their mean).
      reference_targets: (pointings, 3) each reference pointing's target. A trial at a
        target no reference pointing went to is scored against all of them (its hand
        deviation then says little: a generalisation target's shift is the number).

    Returns:
      ``[lane][block]``: metric -> (T,).
    """
    ref_hand = np.asarray(reference_hand)
    ref_outer = np.asarray(reference_qdot_outer)
    ref_targets = np.asarray(reference_targets, float)
    lanes = len(ref_hand)
    per_lane = [[] for _ in range(lanes)]

    def reference(where):  # (T, ...) the mean reference of each trial's target
        same = np.all(np.isclose(where[:, None], ref_targets[None], atol=1e-9), -1)  # (T, P)
        same[~same.any(1)] = True
        w = same / same.sum(1, keepdims=True)
        return np.einsum("tp,lp...->lt...", w, ref_hand), np.einsum("tp,lp...->lt...", w, ref_outer)

    for *_, out, where in blocks:
        o = out["outcome"]._replace(trace=None)  # no metric needs the traces
        T = np.shape(o.reach_window)[1]
        flat = jax.tree_util.tree_map(
            lambda x, T=T: np.reshape(x, (lanes * T,) + np.shape(x)[2:]), o
        )
        hand, outer = reference(np.asarray(where, float))
        m = engine.score(
            flat,
            hand.reshape((lanes * T,) + hand.shape[2:]),
            outer.reshape((lanes * T,) + outer.shape[2:]),
        )
        for lane in range(lanes):
            per_lane[lane].append({k: v.reshape(lanes, T)[lane] for k, v in m.items()})
    return per_lane


def learning_predictions(curves, imposed_C, baseline, releases=None) -> dict:
    """Numbers beyond the seed: learning within each block, and each block of trials'
    after-effect, signed with its interval.

    The after-effect of a block of trials is its shift toward the imposed C in two
    windows, its first three trials (an error-based after-effect lives there:
    Diedrichsen et al. 2010) and the rest, each against the ``baseline`` block's
    recorded trials (Welch's interval of the difference), for one subject:
    "toward C" where the interval lies above 0, "away from C" below, else "none".
    ``releases``: the transparent blocks of trials that follow a field (None: every
    block of trials).
    """

    def block(name):
        sel = curves.block == name
        return curves.where(sel, drop=True)

    out = {}
    names = list(dict.fromkeys(curves.block.values.tolist()))
    for name in names:
        b = block(name)
        x = np.asarray(b.learnt.values)
        change = x[-1] - x[0]
        reached = np.flatnonzero(np.abs(x - x[0]) >= 0.9 * abs(change)) if change else []

        def ends(v):
            return float(v.values[0]), float(v.values[-1])

        out[name] = {
            "trials": int(len(x)),
            "learnt_first_N_m": float(x[0]),
            "learnt_last_N_m": float(x[-1]),
            "trials_to_90pct_of_block_change": int(reached[0]) if len(reached) else None,
            "shift_first": ends(b.shift_toward_C)[0],
            "shift_last": ends(b.shift_toward_C)[1],
            "residual_imposed_first": ends(b.residual_imposed)[0],
            "residual_imposed_last": ends(b.residual_imposed)[1],
            "cuff_force_first_N": ends(b.cuff_force)[0],
            "cuff_force_last_N": ends(b.cuff_force)[1],
        }
    base = checks._window(curves, baseline, None, None)
    after = {}
    for name in names:
        trials = int((curves.block == name).sum())
        recorded_all = bool(np.all(curves.recorded.where(curves.block == name, drop=True)))
        if name == baseline or not recorded_all or (releases is not None and name not in releases):
            continue  # a paired block (its practice comes first) or a field's block
        windows = {}
        for label, (lo, hi) in (("first 3", (0, 3)), ("rest", (3, trials))):
            w = checks._window(curves, name, (lo, hi), None)
            if w.shape[-1] == 0:
                continue
            e = stats.welch(base, w)
            windows[label] = {
                "trials": [lo, min(hi, trials)],
                "shift": e.mean,
                "low": None if not e.testable else e.low,
                "high": None if not e.testable else e.high,
                "n": e.n,
                "direction": checks.direction_of(e),
            }
        after[name] = windows
    out["after_effects"] = {
        "baseline": baseline,
        "imposed_C": np.asarray(imposed_C, float).tolist(),
        "blocks": after,
    }
    return out


def mode_coords(protocol) -> dict:
    """The ``mode`` dimension's coordinates: name, description, k and eps of each mode."""
    return {
        "mode": ("mode", np.array([m[0] for m in protocol])),
        "mode_description": ("mode", np.array([m[1] for m in protocol])),
        "k": ("mode", np.array([m[2] for m in protocol], float)),
        "eps": ("mode", np.array([m[3] for m in protocol], float)),
    }


def dataset_attrs(spec) -> dict:
    return {
        "title": f"absynth paper {spec.name}",
        "config_hash": spec.config_hash(),
        "config": json.dumps(spec.effective, sort_keys=True),
    }


def dataset(protocol, values, plan, spec):
    names = [m[0] for m in protocol]
    coords = mode_coords(protocol) | {
        "C_value": (
            ("mode", "C_row", "joint"),
            np.array([np.asarray(m[4], float) for m in protocol]),
        ),
        "rep": ("rep", np.arange(plan.n_points)),
        "seed": ("rep", plan.seeds.astype(np.int32)),
    }
    data = {k: np.stack([values[m][k] for m in names]) for k in metrics.METRIC_NAMES}
    excluded = data["diverged"].astype(bool)
    return datasets.metrics_dataset(("mode", "rep"), coords, data, excluded, dataset_attrs(spec))


def traces(protocol, outs, cfg, dt):
    names = [m[0] for m in protocol]
    n, samples = outs[names[0]].hand.shape[:2]
    coords = {
        "mode": ("point", np.repeat(names, n)),
        "rep": ("point", np.tile(np.arange(n), len(names))),
        "condition": ("point", np.repeat([f"{m[0]}: {m[1]}" for m in protocol], n)),
    }
    stacked = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *(outs[m] for m in names))
    return datasets.traces_dataset(
        coords,
        stacked.trace,
        stacked.hand,
        stacked.reach_window,
        {"title": "absynth paper traces"},
        time=cfg.sample_times(dt, samples),
        rate_hz=1.0 / (cfg.decimation * dt),
    )


def protocol_geometry(plan, mode_1, imposed_C) -> dict:
    """Where the protocol points, and whether mode 3's coupling can be obeyed exactly there.

    The seed: "Each pointing starts at a fixed reference point beside the subject
    torso. The reaching target is placed in front of him, about 20 cm under and
    30 cm left from the starting point." Below (z) and left (y) are the seed's;
    the seed gives no forward distance, so ``PAPER_TARGET``'s 10 cm forward (x)
    is assumed: enough to put a target that starts beside the torso in front of
    it. Mode 3's coupling is checked by the reachability test of a subject that
    held it as its own synergy (the minimum-jerk path with ``C qdot = 0``
    exactly, inside the arm's ranges, the coupling well posed). The subject's own
    synergy gets ``reachability.identifiability``: how far below r2 = 1 the reach's
    kinematics leave the runner-up pair when the synergy is held exactly.
    """
    subject = plan.subjects()[0]
    C = np.asarray(imposed_C, float)
    reason = reachability.check_targets(subject._replace(synergy=C[0]), plan.targets[:1])[0]
    return {
        "built_in_identifiability": reachability.identifiability(subject, plan.targets[0]),
        "start_point_m": np.asarray(mode_1.start[0], float).round(4).tolist(),
        "target_offset_m": plan.targets[0].round(4).tolist(),
        "imposed_C": C.tolist(),
        "imposed_C_feasible": not reason,
        "imposed_C_reason": reason or None,
        "built_in_synergy": np.asarray(subject.synergy, float).tolist(),
    }

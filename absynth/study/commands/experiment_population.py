"""An experiment on a population of simulated subjects: ``--subjects N``.

Every subject runs the whole experiment (``absynth.study.commands.experiment``), learning
across its trials: the subjects are the lanes of one compiled scan over trials,
so N subjects cost one program, not N. Each subject's first block identifies its
own coupling, which its "identified" and "pca" blocks impose; every other block
imposes the same C on everyone. Each subject has its own noise seeds.

The claims are then tested twice (``absynth.study.analysis.claims``, their thresholds
those of the file):

* on subject means, paired across subjects: each subject's mean over its
  pointings is one observation, so the effect sizes and intervals are those of
  the population, not of one person's pointings;
* per subject, on its own pointings: the share of subjects for whom each claim
  holds.
"""

import sys
import time
from pathlib import Path

import jax
import numpy as np

from absynth.sim import batch, controller, metrics
from absynth.sim import plant as plant_lib
from absynth.store import datasets, rundir
from absynth.study.analysis import (
    claims,
    claims_text,
    identify,
    reachability,
    stats,
    variability,
)
from absynth.study.commands import experiment
from absynth.study.config import experiment_file, grid
from absynth.study.config.schema import ConfigError
from absynth.study.config.sweep_file import sim_config

# What varies between the simulated subjects by default, besides sex, stature and
# mass (ANSUR II, study/population.py): the reflex delay over the long-latency
# range the subject's default sits in (30-60 ms; Pruszynski & Scott 2012).
DEFAULT_VARY = {"feedback_delay": [0.03, 0.06]}
POPULATION_SEED = 1
NOISE_SEED_STRIDE = 7919  # lane i's seeds start at i * this (apart from every trial offset)


def population_spec(exp, n_subjects, seed=POPULATION_SEED):
    """The experiment's population as a spec: one ``subject`` axis, one target."""
    raw = experiment_file.spec_raw(exp, n_subjects, seed)
    raw["subject"]["population"].setdefault("vary", dict(DEFAULT_VARY))
    return experiment.resolve_protocol(
        raw, (), "one target on the population", allowed_axes=("subject",)
    )


def run(
    subject_name,
    n_subjects: int,
    run_dir: Path,
    overrides=(),
    stream=None,
    familiarisation: int | None = None,
    washout: int | None = None,
) -> Path:
    """``absynth paper --subjects N``: the seed's experiment on ``n_subjects``."""
    if n_subjects < 2:
        raise ConfigError(
            f"--subjects {n_subjects}: a population has at least 2 subjects (its "
            "statistics are across subjects); omit --subjects for one"
        )
    exp = experiment.seed_experiment(subject_name, overrides, familiarisation, washout)
    return run_experiment(exp, n_subjects, run_dir, stream)


def run_experiment(exp, n_subjects: int, run_dir: Path, stream=None) -> Path:
    """Run an experiment on ``n_subjects`` simulated subjects into ``run_dir``."""
    stream = sys.stderr if stream is None else stream
    if n_subjects < 2:
        raise ConfigError(
            f"--subjects {n_subjects}: a population has at least 2 subjects (its "
            "statistics are across subjects); omit --subjects for one"
        )
    spec = population_spec(exp, n_subjects)
    rundir.check_run_dir(Path(run_dir), resume=False, resumable=False)
    run_dir = Path(run_dir)
    p = plant_lib.build_plant(dt=spec.sim["dt"])
    cfg = sim_config(spec)
    plan = grid.make_plan(spec)
    n_pointings = spec.run["repetitions"]
    experiment.check_block_gains(exp, plan, spec.sim["dt"])
    subject_name = experiment._preset(exp)
    # One lane per subject: rep 0, the target; its pointings are ordered trials.
    lanes = np.ravel_multi_index(
        (np.arange(n_subjects), np.zeros(n_subjects, int), np.zeros(n_subjects, int)), plan.shape
    )
    sc, axes = plan.scenarios(lanes, p)
    C0 = np.broadcast_to(np.asarray(experiment.PLACEHOLDER_C, float), (n_subjects, 1, 4))
    sc = sc._replace(
        field=controller.transparent(C0),
        seed=np.arange(n_subjects, dtype=np.uint32) * NOISE_SEED_STRIDE,
    )
    axes = axes._replace(field=batch.UNBATCHED_FIELD._replace(C=0), seed=0)
    manifest = rundir.start(
        run_dir,
        "experiment",
        name=spec.name,
        seed=spec.run["seed"],
        config_hash=spec.config_hash(),
        config=exp.effective,
        subject=subject_name,
        subjects=n_subjects,
        pointings_per_mode=n_pointings,
        experiment=exp.name,
        experiment_file=experiment_file.shown(exp.path),
    )

    engine = batch.Engine(p, cfg, jax.devices(), log=None)
    lanes = experiment.Blocks(
        engine,
        sc,
        axes,
        plan.seeds[:n_pointings],
        lanes=n_subjects,
        pointing_targets=exp.target_sets["points"],
    )
    print(
        f"{exp.name} on {n_subjects} simulated {subject_name} subjects, {n_pointings} "
        "pointings per paired block",
        file=stream,
    )
    t_start = time.perf_counter()
    first = exp.blocks[0]
    outs = {first.name: lanes.run(first, experiment.PLACEHOLDER_C)}
    cov1 = _subject_covs(outs[first.name])  # (subjects, 4, 4), each pooled over its pointings
    own = [identify.most_linear_pair(c) for c in cov1]
    own_C = np.array([[o["C"]] for o in own], float)
    own_pca = np.array([identify.pca_constraint(c, rows=1)[0] for c in cov1], float)
    pooled_best = identify.most_linear_pair(cov1.mean(0))
    pooled_pca, pooled_unexplained = identify.pca_constraint(cov1.mean(0), rows=1)
    found = {"identified": own_C, "pca": own_pca, first.name: own_C}
    print(f"  {first.name} done", file=stream)
    for b in exp.blocks[1:]:
        C = experiment.resolve_C(b, found)
        found[b.name] = C
        targets = exp.target_sets[b.targets] if b.targets else None
        if np.ndim(C) == 3:  # each subject's own C, in its lane
            own_sc = sc._replace(field=sc.field._replace(C=np.asarray(C, float)))
            out = lanes.run(b, None, targets, sc=own_sc, recorded_C=np.asarray(C, float))
        else:
            out = lanes.run(b, C, targets)
        if b.paired:
            outs[b.name] = out
        print(f"  {b.name} done", file=stream)
    simulated_s = time.perf_counter() - t_start
    protocol = [(b.name, b.description, b.k, b.eps, found[b.name]) for b in exp.paired]

    # (subjects, pointings, ...): each pointing's transparent twin
    ref, ref_outer = outs[first.name].hand, outs[first.name].sums.qdot_outer
    values = {}
    for name, _, _, _, C in protocol:
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), outs[name])
        m = engine.score(
            flat, ref.reshape((-1,) + ref.shape[2:]), ref_outer.reshape((-1,) + ref_outer.shape[2:])
        )
        m = {k: v.reshape(n_subjects, n_pointings) for k, v in m.items()}
        m["constraint_residual"] = _residual_per_subject(C, outs[name].sums)
        values[name] = m
    residual_of = {
        (m, b.name): _residual_per_subject(found[b.name], outs[m].sums)
        for m, *_ in protocol
        for b in exp.blocks
    }
    ds = dataset(protocol, values, plan, spec)
    rundir.atomic_write_bytes(run_dir / "metrics.nc", datasets.to_netcdf(ds))
    imposed = found[exp.imposed]
    curves = learning_curves(
        lanes.blocks,
        engine,
        outs[first.name],
        imposed,
        subject_name,
        ds,
        experiment.cycle(exp.target_sets["points"], n_pointings),
    )
    rundir.atomic_write_bytes(run_dir / "learning.nc", datasets.to_netcdf(curves))
    covs = {m: _subject_covs(outs[m]) for m, *_ in protocol}
    per_pointing = {m: metrics.velocity_covariance(outs[m].sums) for m, *_ in protocol}
    # Each subject's own synergy (a population may vary it); the means have one only if
    # every subject shares it.
    synergies = np.stack([np.asarray(s.synergy, float) for s in plan.subjects()])
    synergies = np.broadcast_to(synergies, (n_subjects, 4)) if len(synergies) == 1 else synergies
    shared = synergies[0] if np.allclose(synergies, synergies[0]) else None

    # Each subject's variability structure over its own pointings (the interval for the
    # identifying block's verdict only), and over subjects for the means.
    ucm, limits = [], []
    for s, subject in enumerate(plan.subjects()):
        arm = reachability.ArmKinematics(subject)
        mine = lambda o, s=s: jax.tree_util.tree_map(lambda x: x[s], o)  # noqa: E731
        ucm.append(
            {
                m: variability.ucm(
                    arm,
                    variability.reach_postures(mine(outs[m]), cfg, p.dt),
                    resamples=999 * (m == first.name),
                )["reach"]
                for m, *_ in protocol
            }
        )
        lim = identify.limits(mine(outs[first.name]).sums, resamples=experiment.BOOTSTRAP)
        lim["null_regression"] = experiment.null_regression_of(
            arm, mine(outs[first.name]), cfg, p.dt
        )
        limits.append(lim)
    ucm_means = {}
    for m, *_ in protocol:
        r = np.array([np.nan if u[m]["r_v"] is None else u[m]["r_v"] for u in ucm], float)
        e = stats.mean_interval(r[np.isfinite(r)])
        ucm_means[m] = {
            "r_v": float(np.nanmean(r)),
            "low": e.low if e.testable else None,
            "high": e.high if e.testable else None,
            "n": e.n,
            "v_ucm": float(np.mean([u[m]["v_ucm"] for u in ucm])),
            "v_ort": float(np.mean([u[m]["v_ort"] for u in ucm])),
        }

    def mean_C(C):
        return np.asarray(C, float).mean(0) if np.ndim(C) == 3 else C

    # On subject means, paired across subjects.
    means = claims.Protocol(
        modes=[(n, d, k, e, mean_C(C)) for n, d, k, e, C in protocol],
        values={m: {k: np.nanmean(v, axis=1) for k, v in values[m].items()} for m in values},
        covs={m: c.mean(0) for m, c in covs.items()},
        per_pointing=covs,
        identified=pooled_best,
        built_in=shared,
        residual_of={k: np.nanmean(r, axis=1) for k, r in residual_of.items()},
        subject=subject_name,
        imposed=exp.imposed,
        unit="subject",
        ucm=ucm_means,
        curves=curves,
        target_sets=exp.target_sets,
    )
    table = claims.claims(means, exp.claims)
    # Per subject, on its own pointings.
    held = {c["claim"]: 0 for c in table}
    testable = {c["claim"]: 0 for c in table}
    per_subject = []
    for s in range(n_subjects):
        one = claims.Protocol(
            modes=[
                (n, d, k, e, np.asarray(C, float)[s] if np.ndim(C) == 3 else C)
                for n, d, k, e, C in protocol
            ],
            values={m: {k: v[s] for k, v in values[m].items()} for m in values},
            covs={m: c[s] for m, c in covs.items()},
            per_pointing={m: c[s] for m, c in per_pointing.items()},
            identified=own[s],
            built_in=synergies[s],
            residual_of={k: r[s] for k, r in residual_of.items()},
            subject=subject_name,
            imposed=exp.imposed,
            ucm=ucm[s],
            curves=curves.isel(subject=s),
            target_sets=exp.target_sets,
        )
        verdicts = {c["claim"]: c for c in claims.claims(one, exp.claims)}
        per_subject.append({k: c["verdict"] for k, c in verdicts.items()})
        for claim, c in verdicts.items():
            if c["testable"] and c["kind"] != "by construction":
                testable[claim] += 1
                held[claim] += c["ok"]
    for c in table:
        n_ok, n_t = held[c["claim"]], testable[c["claim"]]
        c["share"] = f"{n_ok}/{n_t}" if n_t else "-"
    ident = {
        "per_subject": [
            {"most_linear_pair": o, "pca_C": c.tolist(), "limits": lim}
            for o, c, lim in zip(own, own_pca, limits, strict=True)
        ],
        "pooled_mode_1": identify.pairwise(cov1.mean(0)),
        "pooled_most_linear_pair": pooled_best,
        "pooled_pca_C": pooled_pca.tolist(),
        "pooled_pca_unexplained_share": pooled_unexplained,
        "ucm_per_subject": ucm,
    }
    rundir.atomic_write_json(run_dir / "identification.json", ident)
    text = claims_markdown(table, means, ident, n_subjects, n_pointings, ds, exp)
    rundir.atomic_write_text(run_dir / "claims.md", text)
    manifest.update(
        status="complete",
        verdicts={c["claim"]: c["verdict"] for c in table},
        kinds={c["claim"]: c["kind"] for c in table},
        share_of_subjects={c["claim"]: c["share"] for c in table},
        per_subject_verdicts=per_subject,
        summary=claims.summary_line(table),
        familiarisation=exp.paired[0].familiarisation,
        washout=next((b.trials for b in exp.blocks if not b.paired), None),
    )
    manifest["timings"] = experiment.timings(engine, simulated_s, t_start)
    rundir.write_manifest(run_dir, manifest)
    print(text, file=stream)
    return run_dir


def learning_curves(blocks, engine, reference, imposed_C, subject_name, ds, reference_targets):
    """``learning.nc`` of a population: ``paper.learning_curves`` of every subject, over a
    ``subject`` dimension with the subjects' sampled values as coordinates (as in
    ``metrics.nc``)."""
    import xarray as xr

    scores = experiment.score_blocks(
        blocks, engine, reference.hand, reference.sums.qdot_outer, reference_targets
    )
    per = []
    for s in range(reference.hand.shape[0]):
        one = [
            (
                name,
                first,
                np.asarray(C, float)[s] if np.ndim(C) == 3 else C,
                jax.tree_util.tree_map(lambda x, s=s: x[s], out),
                where,
            )
            for name, first, C, out, where in blocks
        ]
        per.append(experiment.learning_curves(one, imposed_C, subject_name, scores[s]))
    curves = xr.concat(per, dim="subject", coords="minimal", compat="override")
    subject_coords = {k: v for k, v in ds.coords.items() if v.dims == ("subject",)}
    curves = curves.assign_coords(subject_coords)
    curves.attrs["title"] = f"absynth paper learning curves, {len(per)} {subject_name} subjects"
    return curves


def _subject_covs(out):
    """(subjects, 4, 4): each subject's joint-velocity covariance pooled over its pointings."""
    pooled = type(out.sums)(*(np.asarray(x).sum(1) for x in out.sums))
    return np.asarray(metrics.velocity_covariance(pooled))


def _residual_per_subject(C, sums):
    """(subjects, pointings) residual of ``C`` (one matrix, or one per subject)."""
    C = np.asarray(C, float)
    out = []
    for s in range(np.shape(sums.steps)[0]):
        one = type(sums)(*(np.asarray(x)[s] for x in sums))
        out.append(metrics.constraint_residual_of(C[s] if C.ndim == 3 else C, one))
    return np.stack(out)


def dataset(protocol, values, plan, spec):
    """``metrics.nc``: (subject, mode, rep), the sampled subject values as coordinates."""
    names = [m[0] for m in protocol]
    coords = experiment.mode_coords(protocol) | {
        "rep": ("rep", np.arange(plan.shape[-1])),
        "seed": ("rep", plan.seeds.astype(np.int32)),
    }
    all_coords = grid.coordinates(plan)
    for name, (dims, vals) in all_coords.items():
        if dims == ("subject",) or name == "subject":
            coords[name] = ("subject", np.asarray(vals))
    data = {
        k: np.stack([values[m][k] for m in names], axis=1) for k in metrics.METRIC_NAMES
    }  # (subject, mode, rep)
    excluded = data["diverged"].astype(bool)
    return datasets.metrics_dataset(
        ("subject", "mode", "rep"), coords, data, excluded, experiment.dataset_attrs(spec)
    )


def claims_markdown(table, p, ident, n_subjects, n_pointings, ds, exp) -> str:
    best = ident["pooled_most_linear_pair"]
    pairs = [tuple(s["most_linear_pair"]["pair"]) for s in ident["per_subject"]]
    counts = {q: pairs.count(q) for q in dict.fromkeys(pairs)}
    verdicts = [s["limits"]["pair_verdict"] for s in ident["per_subject"]]
    unresolved = sum(v == identify.NOT_IDENTIFIABLE for v in verdicts)
    pca_unresolved = sum(
        s["limits"]["pca_verdict"] == identify.NOT_IDENTIFIABLE for s in ident["per_subject"]
    )
    first = p.modes[0][0]
    lines = [
        f"# {exp.name} on {n_subjects} simulated {p.subject} subjects",
        "",
        f"**On subject means: {claims.summary_line(table)}.**",
        "",
        f"{claims_text._sentence(exp.description)}. Protocol: {exp.source}. Each subject ran "
        "the whole experiment "
        f"({n_pointings} pointings per paired block, practice, every block of trials), "
        "learning across its trials. 'simulated' and the verdict are computed on subject "
        "means (each subject's mean over its pointings is one observation), paired across "
        f"the {n_subjects} subjects, with the thresholds of {claims_text.file_of(exp)}; "
        "'share' is the "
        "number of subjects for whom the claim holds on their own pointings, of those for "
        "whom it is testable. Only tests are counted; calibrations and by-construction rows "
        "are listed apart.",
        "",
        f"## Identification ({first})",
        "",
        "Most linear pair per subject: "
        + ", ".join(f"q{q[0]}-q{q[1]} {c}" for q, c in counts.items())
        + f"; of the pooled covariance q{best['pair'][0]}-q{best['pair'][1]} "
        f"(slope {best['slope']:.3f}, r2 {best['r2']:.3f}). On its own pointings, the pair "
        f"ranking is {identify.NOT_IDENTIFIABLE} for {unresolved} of {n_subjects} subjects "
        f"and PCA for {pca_unresolved} (identification.json has each subject's limits). "
        "Blocks whose C is identified impose each subject's own.",
        "",
        "## Across subjects, per paired block",
        "",
        "Mean (SD) over subjects of each subject's mean:",
        "",
    ] + claims_text.per_mode_table(p)
    lines += ["", "## Claims", ""]
    lines += claims_text.claims_table(table, "simulated (subject means)", share=True)
    lines += claims_text.apart_table(table, share=True)
    sub = ds.coords
    lines += [
        "",
        f"Subjects: {int((sub['sex'].values == 'female').sum())} female, "
        f"stature {float(sub['height'].min()):.2f}-{float(sub['height'].max()):.2f} m, "
        f"mass {float(sub['mass'].min()):.0f}-{float(sub['mass'].max()):.0f} kg "
        "(metrics.nc has every subject's sampled values as coordinates).",
        "",
    ]
    return "\n".join(lines)

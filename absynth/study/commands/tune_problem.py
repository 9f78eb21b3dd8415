"""The tuning problem of one config: its batch, references, loss and gradient.

The loss, per reach, averaged over the batch (diverged reaches excluded); with
a ``[protocol]``, per recorded trial of ``tune.blocks`` (default: every
recorded one) of each row's protocol, each against the same trial of its
transparent protocol (so a loss on a wash-out tunes for what remains of the
field once it is off, which flows to the gains only through what was learnt):

    L = w_hand   * hand_path_dev_rms^2                   [m^2]
      + w_energy * dissipated energy, -energy            [J]
      + w_constr * max(0, constraint_residual - r_req)^2  [-]
      + w_coord  * |S - S_ref|_F^2                        [-]

``hand_path_dev_rms`` is measured against the transparent reach of the same
subject, target and seed (no gradient flows into that reference); the
constraint term imposes C (``r_req = 0``: a penalty; ``r_req > 0``: a required
level), so k = 0 is never the trivial optimum; the coordination term compares
the normalised joint-velocity covariance ``S = Sigma / tr(Sigma)`` of the
controlled reach with that of a reference subject's transparent reach (the
healthy preset by default) at the same target and seed: the statistic the
seed's coupling regressions and PCA are made of, independent of speed.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from absynth import jaxenv
from absynth.sim import batch, controller, metrics, protocol, trees
from absynth.sim import plant as plant_lib
from absynth.sim import subject as subj
from absynth.sim.numerics import safe_norm
from absynth.study.config import grid, protocol_config, tune_config
from absynth.study.config.schema import ConfigError
from absynth.study.config.sweep_file import sim_config

TERMS = ("hand_path", "energy", "constraint", "coordination")
FLAGS = ("diverged", "unstable", "unfinished")  # the flagged reaches a loss counts


# Forward mode up to this many free scalars (auto): on an H100 at 1,024 reaches, jacfwd
# took 2.1x the loss for 2 scalars and 2.9x for 6, reverse mode 6.8x and 7.0x
# (benchmarks/results/h100.json); memory is small either way.
FORWARD_MODE_MAX = 8


FIELD = ("k", "eps", "C", "alpha_max", "K", "kp", "kd")


# The numeric loss weights: arguments of the compiled loss, not constants in it.
LOSS_WEIGHTS = tuple(k for k, v in tune_config.LOSS_KEYS.items() if not isinstance(v, str))


def _free_name(key):
    return key.split(".")[1]


def start_values(spec) -> dict:
    """Free parameter -> start value (the fixed [controller] value, else the default)."""
    out = {}
    for key in spec.tune["free"]:
        value = spec.fixed.get(key, controller.FIELD_DEFAULTS._asdict()[_free_name(key)])
        value = np.asarray(value, float)
        if key == "controller.C":
            value = value / np.linalg.norm(value, axis=1, keepdims=True)
        out[_free_name(key)] = value
    return out


def param_columns(theta) -> dict:
    """Flat, named values of the parameters, for the log: ``controller.C[0][1]``."""
    cols = {}
    for name, value in theta.items():
        value = np.asarray(value)
        if value.ndim == 0:
            cols[f"controller.{name}"] = float(value)
        else:
            for idx in np.ndindex(value.shape):
                cols[f"controller.{name}" + "".join(f"[{i}]" for i in idx)] = float(value[idx])
    return cols


class Problem:
    """The tuning problem of one config: batch, references, loss and its gradient."""

    def __init__(self, spec, plant=None, check=None):
        self.spec = spec
        self.plant = plant or plant_lib.build_plant(dt=spec.sim["control_dt"])
        self.cfg = sim_config(spec)
        self.engine = batch.Engine(self.plant, self.cfg, jax.devices()[:1])
        self.check = check
        self.plan = grid.make_plan(spec, check=check)
        self.weights = spec.tune["loss"]
        self.theta0 = start_values(spec)
        lo = {_free_name(k): b[0] for k, b in spec.tune["bounds"].items()}
        hi = {_free_name(k): b[1] for k, b in spec.tune["bounds"].items()}
        self.lower = {n: np.full(np.shape(v), lo[n]) for n, v in self.theta0.items()}
        self.upper = {n: np.full(np.shape(v), hi[n]) for n, v in self.theta0.items()}
        for n, v in self.theta0.items():
            if np.any(v < self.lower[n]) or np.any(v > self.upper[n]):
                raise ConfigError(
                    f"controller.{n} = {v.tolist()}: the start value lies outside "
                    f"tune.bounds [{lo[n]:g}, {hi[n]:g}]"
                )
        n_free = sum(np.size(v) for v in self.theta0.values())
        mode = spec.tune["gradient"]
        self.mode = (
            ("forward" if n_free <= FORWARD_MODE_MAX else "reverse") if mode == "auto" else mode
        )
        self.n_free = n_free
        self._fns = {}
        # With a [protocol], each batch row is a learning subject's ordered trials and the
        # loss averages the recorded trials of tune.blocks (default: every recorded one).
        if spec.tune["risk"] == "cvar" and "subject" not in self.plan.dims:
            raise ConfigError("tune.risk = 'cvar': a risk over subjects needs a subject.population")
        self.schedule = protocol_config.schedule_of(self.plan, self.plant)
        if self.schedule is not None:
            blocks = spec.tune["blocks"]
            used = (
                np.ones(self.schedule.n, bool)
                if blocks is None
                else np.isin(self.schedule.block, blocks)
            )
            self.in_loss = used

    # --- batches ---------------------------------------------------------

    def batch(self, plan=None, step=None):
        """Host arrays of the batch (seeds resampled for ``step`` when asked)."""
        plan = plan or self.plan
        if step is not None and self.spec.tune["resample"]:
            seeds = grid.seeds_for(
                (self.spec.run["seed"] * 1_000_003 + step + 1) % 2**32, self.spec.run["repetitions"]
            )
            plan = dataclasses.replace(plan, seeds=seeds)
        sc, axes = plan.scenarios(np.arange(plan.n_points), self.plant)
        trials = self.spec.run["familiarisation"]
        if self.schedule is None and trials:  # a single reach: of a subject who practised
            sc, axes = self.engine.familiarise("covariance", sc, axes, trials=trials)
        return sc, axes  # (a protocol's practice trials familiarise its lanes)

    @staticmethod
    def groups(plan) -> np.ndarray:
        """The subject of each row of ``plan``'s batch (all 0 without a population)."""
        if "subject" not in plan.dims:
            return np.zeros(plan.n_points, np.int32)
        pos = plan.dims.index("subject")
        return np.unravel_index(np.arange(plan.n_points), plan.shape)[pos].astype(np.int32)

    def references(self, sc, axes, groups=None):
        """Transparent hand paths of the batch and the reference subject's covariances.

        Both batches share one compiled program: the reference subject is
        repeated on the rows the batch varies its subject on.
        """
        ref_sc, ref_axes = trees.transparent(sc, axes)
        ref_subject = subj.PRESETS[self.weights["coordination_reference"]]()
        n = trees.batch_size(sc, axes)
        other_sc = ref_sc._replace(subject=trees.like(ref_subject, ref_axes.subject, n))
        if self.schedule is None:
            own = self.engine.run("covariance", ref_sc, ref_axes)
            other = self.engine.run("covariance", other_sc, ref_axes)
        else:  # the same protocol with the field off: (rows, trials, ...)
            transparent = np.ones(n, bool)
            own, other = (
                self.schedule.run(self.engine, "covariance", x, ref_axes, transparent)
                for x in (ref_sc, other_sc)
            )
        return {
            "hand": own["hand"],
            "cov": other["normalized_cov"],
            "bad": own["diverged"] | other["diverged"],
            "group": np.zeros(n, np.int32) if groups is None else np.asarray(groups, np.int32),
        }

    # --- loss ------------------------------------------------------------

    def _field(self, theta):
        values = {}
        for name in FIELD:
            if name in theta:
                v = theta[name]
                if name == "C":
                    v = v / safe_norm(v, axis=1, keepdims=True)
            else:
                default = controller.FIELD_DEFAULTS._asdict()[name]
                v = jnp.asarray(self.spec.fixed.get(f"controller.{name}", default), jnp.float32)
            values[name] = v
        # the viscous law as k times a named form of C: its K, in the loss's own arithmetic
        form = self.spec.fixed.get("controller.K_form")
        return controller.of_law(controller.field(**values), form, jnp)

    def loss_weights(self) -> dict:
        """The config's numeric loss weights, as the arrays the compiled loss takes."""
        return trees.host_floats({k: np.asarray(self.weights[k], float) for k in LOSS_WEIGHTS})

    def loss(self, theta, sc, axes, refs, weights=None, remat=False):
        """``(total, terms)``: the batch-mean loss and each weighted term.

        ``weights``: the numeric loss weights (``LOSS_WEIGHTS``; default the
        config's), arrays of the compiled program, so a config that changes only
        weights compiles nothing new. ``remat``: rematerialise the rollouts'
        samples, for reverse mode.
        """
        w = self.loss_weights() if weights is None else weights
        cfg = dataclasses.replace(self.cfg, remat=remat)
        sc = sc._replace(field=self._field(theta))
        run_axes = axes._replace(field=trees.UNBATCHED_FIELD)

        def one(out, ref_hand, ref_cov):
            m = metrics.reach_metrics(out, ref_hand, cfg, self.plant.dt)
            excess = jnp.maximum(m["constraint_residual"] - w["residual_target"], 0.0)
            coord = jnp.sum((metrics.normalized_covariance(out.sums) - ref_cov) ** 2)
            terms = {
                "hand_path": w["hand_path"] * m["hand_path_dev_rms"] ** 2,
                "energy": w["energy"] * -m["energy"],
                "constraint": w["constraint"] * excess**2,
                "coordination": w["coordination"] * coord,
            }
            return terms, m["diverged"], m["unstable"] | m["unfinished"], m["unstable"]

        if self.schedule is None:
            f = batch.vmapped(self.plant, cfg, run_axes, one)
            terms, diverged, flagged, unstable = f(sc, refs["hand"], refs["cov"])
            keep = ~(diverged | refs["bad"])
            bad = ~keep
        else:
            s = self.schedule
            n = refs["hand"].shape[0]
            run = protocol.trials(self.plant, cfg, run_axes)
            _, outs = run(sc, sc.learnt, jnp.zeros(n, bool), s.rows)
            recorded = jax.tree_util.tree_map(lambda x: x[:, s.recorded], outs["outcome"])
            terms, diverged, flagged, unstable = jax.vmap(jax.vmap(one))(
                recorded, refs["hand"], refs["cov"]
            )
            keep = ~(diverged | refs["bad"])
            in_loss = jnp.asarray(self.in_loss)[None, :]
            bad = ~keep & in_loss  # the trials left out of the loss are not diverged
            keep = keep & in_loss
        count = jnp.maximum(jnp.sum(keep), 1)
        means = {k: jnp.sum(jnp.where(keep, v, 0.0)) / count for k, v in terms.items()}
        total = sum(means.values())
        per_subject = self._per_subject(sum(terms.values()), keep, refs["group"])
        if self.spec.tune["risk"] == "cvar":
            total = cvar(per_subject, self.spec.tune["cvar_alpha"])
        # The reaches kept in the loss that oscillated or never stopped: counted, not dropped.
        return total, means | {
            "diverged": jnp.sum(bad),
            "unstable": jnp.sum(keep & unstable),
            "unfinished": jnp.sum(keep & flagged & ~unstable),
            "per_subject": per_subject,
        }

    def _per_subject(self, loss, keep, group):
        """Each subject's mean loss over its kept reaches (and trials)."""
        n_groups = (
            int(self.plan.shape[self.plan.dims.index("subject")])
            if ("subject" in self.plan.dims)
            else 1
        )
        g = jnp.broadcast_to(group.reshape((-1,) + (1,) * (loss.ndim - 1)), loss.shape).ravel()
        kept = jnp.where(keep, loss, 0.0).ravel()
        sums = jax.ops.segment_sum(kept, g, num_segments=n_groups)
        counts = jax.ops.segment_sum(keep.ravel().astype(loss.dtype), g, num_segments=n_groups)
        return sums / jnp.maximum(counts, 1.0)

    def value_and_grad(self, theta, sc, axes, refs, weights=None):
        key = ("grad", self.mode, trees.axes_key(axes))
        if key not in self._fns:
            if self.mode == "reverse":

                def fn(theta, sc, refs, weights):
                    (total, terms), grad = jax.value_and_grad(self.loss, has_aux=True)(
                        theta, sc, axes, refs, weights, remat=True
                    )
                    return total, terms, grad
            else:

                def fn(theta, sc, refs, weights):
                    flat, unravel = ravel_pytree(theta)

                    def f(x):
                        total, terms = self.loss(unravel(x), sc, axes, refs, weights)
                        return total, (total, terms)

                    jac, (total, terms) = jax.jacfwd(f, has_aux=True)(flat)
                    return total, terms, unravel(jac)

            self._fns[key] = jax.jit(fn, compiler_options=jaxenv.compiler_options())
        weights = self.loss_weights() if weights is None else weights
        return self._fns[key](theta, trees.host_floats(sc), refs, weights)

    def evaluate(self, theta, sc, axes, refs, weights=None):
        key = ("eval", trees.axes_key(axes))
        if key not in self._fns:
            self._fns[key] = jax.jit(
                lambda t, s, r, w: self.loss(t, s, axes, r, w),
                compiler_options=jaxenv.compiler_options(),
            )
        weights = self.loss_weights() if weights is None else weights
        return self._fns[key](theta, trees.host_floats(sc), refs, weights)


def cvar(losses, alpha):
    """Conditional value at risk: the mean of the worst ``ceil(alpha n)`` of ``losses``."""
    k = max(1, int(np.ceil(alpha * losses.shape[0])))
    return jnp.mean(jax.lax.top_k(losses, k)[0])

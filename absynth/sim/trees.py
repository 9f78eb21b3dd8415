"""A batch's host pytrees: which leaves are batched (``in_axes``), its size and rows,
and the same batch with its field off, a field of its own or naive subjects.

Pure numpy on host trees (no JAX compile): what the engine (``batch``) and every
command build their batches with.
"""

import jax
import jax.numpy as jnp
import numpy as np

from absynth.sim import controller, learning
from absynth.sim.controller import FieldParams
from absynth.sim.types import Scenario

UNBATCHED_FIELD = FieldParams(*(None,) * len(FieldParams._fields))


def host_floats(tree):
    """The one float cast: float64 host leaves to JAX's default float type."""
    floats = jnp.result_type(float)

    def cast(x):
        x = np.asarray(x)
        return x.astype(floats) if x.dtype == np.float64 else x

    return jax.tree_util.tree_map(cast, tree)


def transparent(sc: Scenario, axes: Scenario):
    """The same batch with the field off (k = 0), nothing of the field batched."""
    return sc._replace(field=controller.transparent()), axes._replace(field=UNBATCHED_FIELD)


def per_row(tree, axes, n: int):
    """Every leaf of ``tree`` with a leading axis of ``n`` rows (unbatched ones repeated)."""
    return jax.tree_util.tree_map(
        lambda a, x: np.asarray(x) if a == 0 else np.broadcast_to(x, (n,) + np.shape(x)),
        axes,
        tree,
        is_leaf=lambda x: x is None,
    )


def naive_learnt(sc: Scenario, axes: Scenario):
    """The batch with naive subjects (batched by row)."""
    naive = learning.naive_host(batch_size(sc, axes))
    return sc._replace(learnt=naive), axes._replace(learnt=learning.BATCHED)


def field_off(sc: Scenario, axes: Scenario) -> Scenario:
    """The same batch with the field off (every law's gains zero), every leaf batched as
    before (so it runs through the same compiled program)."""
    return sc._replace(field=controller.off(sc.field, True, np))


def with_field(sc: Scenario, axes: Scenario, params: FieldParams):
    """The same batch under one field for every rollout."""
    return sc._replace(field=params), axes._replace(field=UNBATCHED_FIELD)


def like(tree, axes, n: int):
    """``tree`` (one point's values) as ``n`` rows wherever ``axes`` batches a leaf.

    So a batch built from other values (a reference subject, say) has the same
    ``in_axes`` as the batch it stands beside, and runs through its compiled program.
    """
    return jax.tree_util.tree_map(
        lambda a, x: np.broadcast_to(np.asarray(x), (n,) + np.shape(x)) if a == 0 else x,
        axes,
        tree,
        is_leaf=lambda x: x is None,
    )


def rows(sc: Scenario, axes: Scenario, index) -> Scenario:
    """The batch's rows ``index`` (an integer array) of every batched leaf; the rest as is."""
    return jax.tree_util.tree_map(
        lambda a, x: np.asarray(x)[index] if a == 0 else x, axes, sc, is_leaf=lambda x: x is None
    )


def in_axes(tree, batched=()):
    """The vmap ``in_axes`` of ``tree``: 0 for every leaf at or under one of the dotted
    paths ``batched`` ("field.k", "subject", "target", ...), None for the rest.

    The one way a batch's ``in_axes`` is built; with no paths, nothing is batched. A
    path that names nothing in the tree is an error that lists the tree's leaves.
    """
    wanted, found = set(batched), set()

    def axis(path, _):
        dotted = ".".join(getattr(p, "name", str(p)) for p in path)
        hit = {w for w in wanted if dotted == w or dotted.startswith(w + ".")}
        found.update(hit)
        return 0 if hit else None

    axes = jax.tree_util.tree_map_with_path(axis, tree)
    if wanted - found:
        leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
        names = [".".join(getattr(p, "name", str(p)) for p in path) for path, _ in leaves]
        raise ValueError(f"in_axes: no leaf at {sorted(wanted - found)}; the leaves: {names}")
    return axes


def axes_key(axes) -> tuple:
    """A hashable form of an ``in_axes`` tree (which leaves are batched)."""
    return tuple(jax.tree_util.tree_leaves(axes, is_leaf=lambda x: x is None))


def batch_size(sc: Scenario, axes: Scenario) -> int:
    """Rollouts in the batch: the leading length of any batched leaf (1 if none is)."""
    pairs = zip(
        jax.tree_util.tree_leaves(axes, is_leaf=lambda x: x is None),
        jax.tree_util.tree_leaves(sc),
        strict=True,
    )
    sizes = {np.shape(x)[0] for a, x in pairs if a == 0}
    if len(sizes) > 1:
        raise ValueError(f"batched leaves disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else 1

"""Several devices: a batch of scenes sharded over a one-axis ``scenes`` mesh.

``score_batch`` uses this when JAX sees more than one device (``jax.devices()``; on CPU
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N). The batch is padded to a multiple of the
device count with copies of its last scene (so padding rooms are real, finite rooms of the same cost and
change nothing: scenes are independent under ``vmap``) and placed with ``NamedSharding(mesh, P("scenes"))``
(parameters replicated). Every device runs the same vmapped ``score`` on its own slice, with no cross-device
traffic: as one ``shard_map`` program, or, for a program with host callbacks (the human field), as that
program dispatched to each device on its shard (``strategy``). The caller gets the unpadded ``[B, ...]``
leaves back.
"""
from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache, partial
from typing import Any  # jax.Device is a variable to type checkers: devices are typed Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "scenes"


def batch_size(tree) -> int:
    """The leading (scene) axis of a stacked pytree."""
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves or np.ndim(leaves[0]) == 0:
        raise ValueError("score_batch needs scenes stacked along a leading axis (stack_scenes)")
    return int(np.shape(leaves[0])[0])


def scene_mesh(devices: Sequence[Any]) -> Mesh:
    """A one-axis mesh named ``scenes`` over ``devices``."""
    return Mesh(np.asarray(list(devices), dtype=object), (AXIS,))


def pad_batch(tree, multiple: int):
    """Pad every leaf's leading axis to a multiple of ``multiple`` with copies of its last entry."""
    b = batch_size(tree)
    extra = (-b) % multiple
    if extra == 0:
        return tree
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0), tree)


def unpad(tree, b: int):
    """The first ``b`` entries of every leaf's leading axis."""
    return jax.tree_util.tree_map(lambda x: x if x.shape[0] == b else x[:b], tree)


@partial(jax.jit, static_argnames=("fn", "mesh"))
def _spmd(batched, replicated, fn, mesh: Mesh):
    # check_vma=False: the per-shard program has no collectives, and the human field's lax.cond branches mix
    # shard-varying and replicated values, which the varying-axes type check would reject
    return jax.shard_map(fn, mesh=mesh, in_specs=(P(AXIS), P()), out_specs=P(AXIS),
                         check_vma=False)(batched, replicated)


def _walk(jaxpr) -> bool:
    for eqn in jaxpr.eqns:
        if "callback" in eqn.primitive.name:
            return True
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns") and _walk(inner):
                    return True
    return False


@lru_cache(maxsize=256)
def _has_host_callback(fn, avals) -> bool:
    batched, replicated = jax.tree_util.tree_unflatten(avals[0], avals[1])
    return _walk(jax.make_jaxpr(fn)(batched, replicated).jaxpr)


def strategy(fn, batched, replicated, rows: int | None = None) -> str:
    """``"spmd"``: one program partitioned over the mesh (``shard_map``); ``"per_device"``: the same program
    dispatched to every device on its own shard, for programs with host callbacks (the human field's
    Dijkstra and schedule sorts). In one SPMD program on two CPU devices such a callback hung (JAX 0.10, 2
    cores; a toy callback on 4 x 100,000 floats did not return in 40 s): every callback waited to read its
    arguments, which JAX first copies to CPU device 0."""
    leaves, tree = jax.tree_util.tree_flatten((batched, replicated))
    nb = len(jax.tree_util.tree_leaves(batched))  # the batched leaves come first

    def aval(i, x):  # one device's rows of a batched leaf (``rows``), a replicated leaf as it is
        shape = tuple(np.shape(x))
        if i < nb and rows is not None:
            shape = (rows,) + shape[1:]
        return jax.ShapeDtypeStruct(shape, jnp.result_type(x))

    avals = tuple(aval(i, x) for i, x in enumerate(leaves))
    return "per_device" if _has_host_callback(fn, (tree, avals)) else "spmd"


_LOCAL: dict = {}


def _per_device(padded, rep, local, mesh: Mesh, sharding: NamedSharding):
    """Run the jitted ``local`` on every device's own shard (asynchronously), then join the shards back into
    arrays sharded like the input."""
    devices = list(mesh.devices.flat)
    leaves, tree = jax.tree_util.tree_flatten(padded)
    per = [{s.device: s.data for s in x.addressable_shards} for x in leaves]
    outs = [local(jax.tree_util.tree_unflatten(tree, [p[d] for p in per]), jax.device_put(rep, d))
            for d in devices]
    b = batch_size(padded)
    return jax.tree_util.tree_map(
        lambda *xs: jax.make_array_from_single_device_arrays((b,) + xs[0].shape[1:], sharding, list(xs)),
        *outs)


def map_sharded(fn, batched, replicated, devices: Sequence[Any], how: str | None = None, local=None):
    """``fn(batched, replicated)`` with ``batched`` (leading scene axis) sharded over ``devices``.

    ``fn`` must map its batch rows independently (a ``vmap``) and be hashable and stable across calls (one
    compile per ``fn``, mesh and padded shape). ``"per_device"`` runs ``local`` (a jitted ``fn``; default
    ``jax.jit(fn)``), compiled once per device. ``how`` forces a ``strategy``."""
    b = batch_size(batched)
    mesh = scene_mesh(devices)
    sh = NamedSharding(mesh, P(AXIS))
    padded = jax.device_put(pad_batch(batched, len(devices)), sh)
    how = how or strategy(fn, batched, replicated, rows=batch_size(padded) // len(devices))
    if how == "per_device":
        local = local or _LOCAL.setdefault(fn, jax.jit(fn))
        return unpad(_per_device(padded, replicated, local, mesh, sh), b)
    rep = jax.device_put(replicated, NamedSharding(mesh, P()))
    return unpad(_spmd(padded, rep, fn, mesh), b)

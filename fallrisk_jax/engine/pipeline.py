"""The jitted entry points: one scene or a padded batch of scenes -> per-field ``FieldRisk``.

``score(scene, params, cfg, fields)`` is a pure function of device data; ``cfg`` and ``fields`` are static.
``score_jit`` / ``score_batch`` are the compiled forms (``score_batch`` vmaps over a leading scene axis and,
when JAX sees several devices, shards that axis over them: ``engine.sharding``).
``total_risk`` is a scalar convenience for gradients ("what if" questions).
"""
from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache, partial
from typing import Any  # jax.Device is a variable to type checkers: devices are typed Any

import jax
import jax.numpy as jnp

from fallrisk_jax.config import Config
from fallrisk_jax.engine.fields import field_tau, get_field
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import barriers, object_geometry, release
from fallrisk_jax.engine.risk import FieldRisk, evaluate
from fallrisk_jax.engine.sharding import batch_size, map_sharded
from fallrisk_jax.scene.device import Scene

# the fields whose loads never read the scene's voxel grids (occupancy, labels; the wind casts its shelter
# rays against ``scene.solids``): a batch scored only under these needs no grid painted (``batch.stream``;
# ``tests/test_batch.py`` checks it on the traced program). Any other field (human, a plugin) reads them.
GRIDLESS_FIELDS = frozenset({"earthquake", "wind"})


def reads_grid(fields: Sequence[str]) -> bool:
    """Whether scoring ``fields`` reads the scene's occupancy or label grid."""
    return any(f not in GRIDLESS_FIELDS for f in fields)


def score(scene: Scene, params: Params, cfg: Config, fields: tuple[str, ...] = ("earthquake", "wind")
          ) -> dict[str, FieldRisk]:
    """Risk of every (padded) object under each named field. Pure; jit/vmap it freely."""
    geom = object_geometry(scene, params, cfg.physics.n_directions, cfg.physics.rolling_resistance)
    bar = barriers(geom, cfg.physics.gravity)
    rel = release(geom, cfg.physics.gravity, cfg.risk.length_softness_m)
    out = {}
    for name in fields:
        load = get_field(name)(scene, geom, params, cfg)
        out[name] = evaluate(load, bar, rel, geom, field_tau(name, params, cfg), cfg.risk.indicator,
                             scene.objects.valid, scene.objects.parent, cfg.physics.gravity,
                             cfg.risk.max_stack_depth)
    return out


_score_jit = jax.jit(score, static_argnames=("cfg", "fields"))


def score_jit(scene: Scene, params: Params, cfg: Config, fields: tuple[str, ...] = ("earthquake", "wind")
              ) -> dict[str, FieldRisk]:
    """Compiled ``score`` (one compile per padded shape, config and field tuple)."""
    for name in fields:  # import plugin fields (human, push) before tracing, never inside it
        get_field(name)
    return _score_jit(scene, params, cfg, fields)


@partial(jax.jit, static_argnames=("cfg", "fields"))
def _score_batch(scenes: Scene, params: Params, cfg: Config, fields: tuple[str, ...]) -> dict[str, FieldRisk]:
    return jax.vmap(lambda s: score(s, params, cfg, fields))(scenes)


@partial(jax.jit, static_argnames=("cfg", "fields"))
def score_stacked(stacked, params: Params, cfg: Config, fields: tuple[str, ...] = ("earthquake", "wind")
                  ) -> dict[str, FieldRisk]:
    """``score_batch`` on one device of a chunk whose grids are still painted codes
    (``scene.device.StackedCodes``): the grids are computed inside this program, where XLA computes only
    the cells the fields read (the streamed runner's path; the same numbers as ``score_batch`` of
    ``stack_to_device``)."""
    from fallrisk_jax.scene.device import stacked_scene

    return jax.vmap(lambda s: score(s, params, cfg, fields))(stacked_scene(stacked))


@lru_cache(maxsize=64)
def _vmapped(cfg: Config, fields: tuple[str, ...]):
    """One stable (hashable) per-shard function per config and field tuple, for ``map_sharded``."""
    def run(scenes: Scene, params: Params) -> dict[str, FieldRisk]:
        return jax.vmap(lambda s: score(s, params, cfg, fields))(scenes)
    return run


def score_batch(scenes: Scene, params: Params, cfg: Config, fields: tuple[str, ...] = ("earthquake", "wind"),
                *, devices: Sequence[Any] | None = None) -> dict[str, FieldRisk]:
    """``scenes`` stacked along a leading axis (same padded shapes) -> ``FieldRisk`` with ``[B, K]``
    leaves.

    ``devices`` (default ``jax.devices()``): with more than one (and more than one scene) the batch is
    sharded over a ``scenes`` mesh axis, padded to a multiple of the device count with copies of its last
    scene, and comes back unpadded (``engine.sharding``); one device is the plain jitted vmap."""
    for name in fields:
        get_field(name)
    devs = list(jax.devices() if devices is None else devices)
    n = min(len(devs), batch_size(scenes))
    if n <= 1:
        if devices is not None and devs:
            scenes, params = jax.device_put((scenes, params), devs[0])
        return _score_batch(scenes, params, cfg, fields)
    fields = tuple(fields)
    return map_sharded(_vmapped(cfg, fields), scenes, params, devs[:n],
                       local=partial(_score_batch, cfg=cfg, fields=fields))  # shares one-device compiles


def total_risk(params: Params, scene: Scene, cfg: Config, fields: tuple[str, ...] = ("earthquake", "wind"),
               key: str = "risk_J") -> jax.Array:
    """Sum over objects and fields of ``risk_J`` (or ``p_fall``): a scalar to differentiate."""
    out = score(scene, params, cfg, fields)
    total = sum((jnp.sum(getattr(r, key)) for r in out.values()), 0.0)
    return jnp.asarray(total)  # an Array even for no fields (``sum`` starts from a Python number)


def stack_scenes(scenes: list[Scene]) -> Scene:
    """Stack equally padded scenes along a new leading axis (for ``score_batch``)."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scenes)

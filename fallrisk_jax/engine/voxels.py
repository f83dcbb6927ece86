"""Voxel occupancy from points on the device (JAX).

``occupancy_from_points(points [N, 3], origin [3], voxel_size, shape)`` -> ``[X, Y, Z] float32`` in {0, 1}:
points are binned by ``floor((p - origin) / voxel_size)``, counts are scatter-added, then clipped to 1. Points
outside the grid, non-finite points and padded rows (``valid`` False) are dropped. ``shape`` is static (jit).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


@partial(jax.jit, static_argnames=("shape",))
def occupancy_from_points(points: jax.Array, origin: jax.Array, voxel_size, shape: tuple[int, int, int],
                          valid: jax.Array | None = None) -> jax.Array:
    """Occupancy grid ``[X, Y, Z]`` float32 (1 where at least one valid point falls in the voxel)."""
    points = jnp.asarray(points)
    ijk = jnp.floor((points - jnp.asarray(origin, points.dtype)) / voxel_size)
    dims = jnp.asarray(shape, ijk.dtype)
    ok = jnp.all(jnp.isfinite(points), axis=1) & jnp.all((ijk >= 0) & (ijk < dims), axis=1)
    if valid is not None:
        ok = ok & jnp.asarray(valid, bool)
    ijk = jnp.where(ok[:, None], ijk, 0).astype(jnp.int32)
    flat = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
    counts = jnp.zeros(shape[0] * shape[1] * shape[2], jnp.float32).at[flat].add(ok.astype(jnp.float32))
    return jnp.clip(counts, 0.0, 1.0).reshape(shape)

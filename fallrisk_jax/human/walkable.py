"""Walkable floor cells from an occupancy grid: free columns and a body-radius erosion (``human.field``).

Conventions: occupancy is [X, Y, Z] (z up), ``voxel_size`` metres per voxel, ``floor_index`` = the z index of
the first voxel layer above the floor surface. Outside the grid counts as blocked (a scan ends at walls).
Paths on the floor grid never cut corners, so two walkable cells are connected iff they are 4-connected.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

__all__ = ["free_columns", "erode_disk"]


def free_columns(occupancy, voxel_size, floor_index, person_height=1.8, floor_clearance=0.05):
    """[X, Y] bool: no occupied voxel between floor_clearance and person_height above the floor.

    Voxels lower than floor_clearance (floor noise, carpet) are ignored. occupancy: [X, Y, Z] bool or
    float (occupied where > 0.5). Jittable for static voxel_size, floor_index and heights.
    """
    occ = jnp.asarray(occupancy)
    occ = occ > 0.5 if occ.dtype != jnp.bool_ else occ
    lo = floor_index + int(math.floor(floor_clearance / voxel_size))
    hi = floor_index + int(math.ceil(person_height / voxel_size))
    lo, hi = max(lo, 0), min(hi, occ.shape[2])
    if hi <= lo:
        return jnp.ones(occ.shape[:2], bool)
    return ~jnp.any(occ[:, :, lo:hi], axis=2)


def _disk_offsets(radius_cells):
    r = int(math.ceil(radius_cells - 1e-9))
    return [(i, j) for i in range(-r, r + 1) for j in range(-r, r + 1)
            if i * i + j * j <= radius_cells ** 2 + 1e-9]


def erode_disk(mask, radius_cells, outside=False):
    """Binary erosion of [X, Y] by a disk (shifted slices of a padded array; jnp, jittable)."""
    mask = jnp.asarray(mask).astype(bool)
    offs = _disk_offsets(radius_cells)
    r = max(max(abs(i), abs(j)) for i, j in offs)
    if r == 0:
        return mask
    X, Y = mask.shape
    p = jnp.pad(mask, r, constant_values=outside)
    out = mask
    for i, j in offs:
        out = out & p[r + i:r + i + X, r + j:r + j + Y]
    return out

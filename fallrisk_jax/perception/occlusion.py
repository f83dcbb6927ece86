"""Stage 4d, pieces of one occluded object joined: the gap between them is the shadow of a nearer segment.

An object seen behind another shows only the parts the nearer one does not hide; clustering makes two
segments of it. Two segments on one support are one object when the sensors' view explains the gap
between them (``join_occluded``):

- **the gap is in a shadow**: the gap is the part of the pair's convex hull (xy cells of ``cfg.obj_cell``
  between the support and the lower of the two tops) farther than ``cfg.cluster_radius`` from both; every
  sight line from every known sensor to it passes a scan point (above the support's band) nearer to the
  sensor, within ``cfg.view_block_radius``: a sensor that saw into the gap would have seen the object
  there, or what is behind it, and then the two are two things. The pieces hide their own insides, so their
  points count; at least ``cfg.occl_shadow_share`` of the gap must be hidden by something else (a nearer
  segment: the occluder);
- **they are one convex solid together**: no point of anything else lies inside the convex hull of their
  points (``cfg.occl_hull_points`` at most: depth noise), and the union is object-sized
  (``cfg.max_object_extent``), its pieces no farther apart than ``cfg.occl_max_gap``;
- both pieces are pieces in their own right (``cfg.piece_factor`` x ``cfg.min_object_points`` points).

Without known sensor positions nothing is joined. ``cfg.occl_max_gap = 0`` turns it off.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import inside_convex
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _hull, sight_blocked

log = logging.getLogger(__name__)


def gap_samples(qa: np.ndarray, qb: np.ndarray, z0: float, cfg: PerceptionConfig) -> np.ndarray:
    """[M, 3] points of the gap between the point sets ``qa`` and ``qb`` on a support at ``z0``:
    ``cfg.obj_cell`` samples of their union's xy hull farther than ``cfg.cluster_radius`` (xy) from both, at
    heights from ``z0 + cfg.stab_contact_height`` to the lower of their tops (95th percentile),
    ``cfg.obj_cell`` apart."""
    u = np.concatenate([qa, qb])
    try:
        hull = _hull(u[:, :2])
    except InputError:  # on a line
        return np.zeros((0, 3))
    cs = cfg.obj_cell
    lo, hi = u[:, :2].min(axis=0), u[:, :2].max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + cs, cs), np.arange(lo[1], hi[1] + cs, cs), indexing="ij")
    cells = np.c_[gx.ravel(), gy.ravel()]
    cells = cells[inside_convex(hull, cells, margin=0.0)]
    if len(cells) == 0:
        return np.zeros((0, 3))
    d, _ = cKDTree(u[:, :2]).query(cells)
    cells = cells[d > cfg.cluster_radius]
    top = min(float(np.percentile(qa[:, 2], 95)), float(np.percentile(qb[:, 2], 95)))
    zs = np.arange(z0 + cfg.stab_contact_height, top, cs)
    if len(cells) == 0 or len(zs) == 0:
        return np.zeros((0, 3))
    return np.c_[np.repeat(cells, len(zs), axis=0), np.tile(zs, len(cells))]


def shadowed(samples: np.ndarray, eyes: np.ndarray, others: cKDTree, cfg: PerceptionConfig) -> np.ndarray:
    """[M] bool: every sensor's sight line to the sample passes a point of ``others`` (a tree of the points
    that may hide it) within ``cfg.view_block_radius``, from ``cfg.view_start`` to that radius short of the
    sample (the samples lie over ``cfg.cluster_radius`` from the pieces' points: a point this close to the
    sight line hides it), in steps of ``cfg.view_step``."""
    out = np.ones(len(samples), bool)
    for e in eyes:
        out &= sight_blocked(e, samples, others, cfg.view_block_radius, cfg.view_start, cfg.view_step,
                             cfg.view_block_radius)
    return out


def _inside_hull(u: np.ndarray, q: np.ndarray) -> int:
    """How many of the points ``q`` lie inside the convex hull of ``u`` (3-D; 0 for a flat ``u``)."""
    if len(q) == 0:
        return 0
    try:
        return int((Delaunay(u).find_simplex(q) >= 0).sum())
    except QhullError:
        return 0


def join_occluded(p: np.ndarray, segs: list, z0: float, eyes: np.ndarray | None,
                  cfg: PerceptionConfig) -> list:
    """The segments (point-index arrays on one support at height ``z0``) with the pieces of one occluded
    object joined (module docstring), nearest pairs first."""
    if eyes is None or len(eyes) == 0 or cfg.occl_max_gap <= 0 or len(segs) < 2:
        return list(segs)
    segs = list(segs)
    minp = cfg.piece_factor * cfg.min_object_points
    above = np.flatnonzero(p[:, 2] > z0 + cfg.plane_tol)
    tree_above = None
    changed = True
    while changed:
        changed = False
        cands = []
        for i in range(len(segs)):
            for j in range(i + 1, len(segs)):
                a, b = segs[i], segs[j]
                if min(len(a), len(b)) < minp:
                    continue
                u = p[np.concatenate([a, b])]
                if np.ptp(u[:, :2], axis=0).max() > cfg.max_object_extent:
                    continue
                gap = float(cKDTree(p[a]).query(p[b])[0].min())
                if cfg.cluster_radius < gap <= cfg.occl_max_gap:
                    cands.append((gap, i, j))
                else:
                    log.debug("occlusion: %d + %d points %.3f m apart", len(a), len(b), gap)
        for _, i, j in sorted(cands):
            a, b = segs[i], segs[j]
            mine = np.zeros(len(p), bool)
            mine[a] = True
            mine[b] = True
            rest = above[~mine[above]]
            if len(rest) == 0:
                continue
            u = p[np.concatenate([a, b])]
            lo, hi = u.min(axis=0), u.max(axis=0)
            box = rest[np.all((p[rest] >= lo) & (p[rest] <= hi), axis=1)]
            n_in = _inside_hull(u, p[box])
            if n_in > cfg.occl_hull_points:  # something else inside: not one solid
                log.debug("occlusion: %d + %d points: %d other points inside their hull", len(a), len(b),
                          n_in)
                continue
            s = gap_samples(p[a], p[b], z0, cfg)
            if len(s) == 0:
                continue
            tree_above = cKDTree(p[above]) if tree_above is None else tree_above
            hid = shadowed(s, eyes, tree_above, cfg)
            if not hid.all():
                log.debug("occlusion: %d + %d points: %d of %d gap samples in view", len(a), len(b),
                          int((~hid).sum()), len(s))
                continue
            by_other = float(shadowed(s, eyes, cKDTree(p[rest]), cfg).mean())
            if by_other < cfg.occl_shadow_share:
                log.debug("occlusion: %d + %d points: %.2f of the gap hidden by others", len(a), len(b),
                          by_other)
                continue
            log.debug("occlusion: joined segments of %d and %d points (gap %d samples in shadow)", len(a),
                      len(b), len(s))
            segs[i] = np.concatenate([a, b])
            del segs[j]
            changed = True
            break
    return segs

"""Stage 3b, support surfaces their objects hide, inferred from the furniture's structure and what rests on
them.

A chair seat or a counter top mostly covered by what stands on it, or seen at a grazing angle, shows only a
small patch of upward-facing points: too small for a support (``cfg.min_support_area``), so what rests on it
used to be searched on the floor, and lost there as part of the chair or the counter. The patch is still
evidence of a surface when

- the furniture's structure carries it: the patch's points belong to a connected structure
  (``furniture.structures``) that reaches down to the floor (legs, a pedestal, side panels), or at least
  ``cfg.covered_depth`` under the patch where something in front hides its lower part;
- something rests on it: a cluster of points above the patch's band, inside the furniture's outline at that
  height, whose lowest points lie at the patch's height (the objects' bases agree on the surface's height).

The surface's extent is the furniture's horizontal extent at that height: the hull of the patch and of the
structure's cells from ``cfg.covered_slab`` under the patch up to ``cfg.covered_base_band`` over its band
(the seat's or the top's edges, the legs' tops under it, the bases of what stands on it), as large and long
as any support must be. A patch seen from below only, over a support already found or a large surface seen
from above (the top of an object standing on it: a book on a shelf's bottom board, too low for a support),
less than ``cfg.board_gap`` under one (its edge), whose extent overlaps a surface at its height (that
surface's own hidden part), or on a vertical face passing its level (``_passing``) is
none.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import boundary_distance, inside_convex, polygon_area
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import structures
from fallrisk_jax.perception.geometry import (
    _clusters,
    _hull,
    _min_area_rect,
    depth_noise,
    rows_lookup,
    unique_cells,
)
from fallrisk_jax.perception.supports import _Region

log = logging.getLogger(__name__)


def _band(r, cfg: PerceptionConfig) -> float:
    """m, a surface's band half-width (as ``segment`` takes it)."""
    return max(cfg.plane_tol, cfg.band_sigmas * r.sigma)


def covered_supports(p: np.ndarray, patches, regions: list, supports: list, floor, eyes: np.ndarray | None,
                     cfg: PerceptionConfig) -> list:
    """The support surfaces inferred from ``patches`` (``gravity.Frame.patches``: upward-facing regions too
    small for a support) by structure and resting objects (module docstring). ``p`` [M, 3] engine frame,
    ``regions`` the large horizontal regions (``gravity.Frame.regions``), ``supports`` the supports found
    among them (``select_supports``), ``floor`` the floor region, ``eyes`` [E, 3] the
    sensors when known. Returns new ``_Region`` s (``covered`` True), lowest first (what rests on a seat
    hides it with a patch of its own top higher up: the lowest patch under it is the surface); none when
    ``cfg.covered_slab`` is 0."""
    patches = [r for r in patches if r.seen_from != "below" and r.z > cfg.min_support_height
               and r.z < cfg.max_headroom and len(r.idx) >= cfg.min_region_points]
    if not patches or cfg.covered_slab <= 0:
        return []
    fband = _band(floor, cfg)
    # the large surfaces seen from above: the supports, and those too low for one (a shelf's bottom board)
    surfaces = supports + [s for s in regions if s is not floor and s.seen_from != "below"
                           and s.area >= cfg.min_support_area and all(s is not t for t in supports)]
    plab, cen, clab = structures(p, fband, cfg.max_headroom, cfg)
    if len(clab) == 0:
        return []
    low = np.full(int(clab.max()) + 1, np.inf)  # each structure's lowest cell
    np.minimum.at(low, clab, cen[:, 2])
    z = p[:, 2]
    out: list = []
    for r in sorted(patches, key=lambda r: r.z):
        b = _band(r, cfg)
        xy = p[r.idx, :2]
        # over a support found already or a large surface seen from above (the top of an object standing on
        # it), or less than a board's gap under one (its edge, its underside's noise)
        if any(s.z < r.z + cfg.board_gap and
               inside_convex(s.hull, xy, margin=-cfg.support_search).mean() > 0.5 for s in surfaces + out):
            log.debug("patch at %.3f: on or at a support", r.z)
            continue

        if _passing(p, r, b, cfg) >= cfg.through_share:
            log.debug("patch at %.3f: on a face passing its level", r.z)
            continue
        ls = plab[r.idx]
        ls = ls[ls >= 0]
        if len(ls) == 0:
            continue
        st = int(np.bincount(ls).argmax())
        if low[st] > max(fband + cfg.structure_gap, r.z - cfg.covered_depth):
            log.debug("patch at %.3f: its structure reaches down to %.3f m only", r.z, low[st])
            continue  # not carried by a structure standing on the floor
        sel = np.flatnonzero((clab == st) & (cen[:, 2] > r.z - cfg.covered_slab)
                             & (cen[:, 2] < r.z + b + cfg.covered_base_band))
        if len(sel) == 0:
            continue
        # the piece of the structure at that height joined to the patch (not another piece of furniture
        # the structure reaches lower down)
        lab = _clusters(cen[sel], cfg.structure_gap)
        d, _ = cKDTree(xy).query(cen[sel, :2], distance_upper_bound=cfg.structure_gap)
        keep = np.isin(lab, np.unique(lab[np.isfinite(d)]))
        allxy = np.concatenate([xy, cen[sel[keep], :2]])
        try:
            hull = _hull(allxy)
        except InputError:
            continue
        _, _, sx, sy, _ = _min_area_rect(allxy)
        area = float(polygon_area(hull))
        # overlapping a surface at its height: that surface's own hidden part (a cabinet top under a globe)
        if any(abs(s.z - r.z) < _band(s, cfg) + b and (inside_convex(s.hull, hull, margin=0.0).any() or
                                                        inside_convex(hull, s.hull, margin=0.0).any())
               for s in surfaces + out):
            log.debug("patch at %.3f: part of a surface at its height", r.z)
            continue
        if area < cfg.min_support_area or max(sx, sy) < cfg.min_support_extent:
            log.debug("patch at %.3f: the structure's extent there %.3f m^2, %.2f m", r.z, area, max(sx, sy))
            continue
        if not _carries(p, z, r, b, hull, eyes, cfg):
            log.debug("patch at %.3f: nothing rests on it", r.z)
            continue
        idx = np.flatnonzero((np.abs(z - r.z) < b) & inside_convex(hull, p[:, :2], margin=0.0))
        reg = _Region(r.z, np.union1d(r.idx, idx), area, hull, max(sx, sy), sigma=r.sigma, ref=r.ref,
                      noise_cap=r.noise_cap, seen_from="above", carries=True, covered=True)
        out.append(reg)
    return out


def _passing(p: np.ndarray, r, b: float, cfg: PerceptionConfig) -> float:
    """Share of the ``cfg.obj_cell`` xy cells of the patch ``r`` (band ``b``) that a vertical face passes: the
    cells holding scan points both from ``cfg.wall_gap`` to ``cfg.wall_reach`` under the band and as far over
    it. A patch of tilted normals on a face (a counter's front near the floor) has the face above and below
    it; under a seat's or a top's seen patch the scan shows its edge face at most, over it what rests on
    it."""
    cs = cfg.obj_cell
    z = p[:, 2]
    near = np.flatnonzero((np.abs(z - r.z) < b + cfg.wall_reach) &
                          inside_convex(r.hull, p[:, :2], margin=-cs))
    if len(near) == 0:
        return 0.0
    zn = z[near]
    keys = np.floor(p[near, :2] / cs).astype(np.int64)
    lo = keys[(zn < r.z - b - cfg.wall_gap)]
    hi = keys[(zn > r.z + b + cfg.wall_gap)]
    mine = unique_cells(np.floor(p[r.idx, :2] / cs).astype(np.int64))
    if len(lo) == 0 or len(hi) == 0:
        return 0.0
    both = rows_lookup(mine, unique_cells(lo)) >= 0
    both &= rows_lookup(mine, unique_cells(hi)) >= 0
    return float(np.mean(both))


def _carries(p: np.ndarray, z: np.ndarray, r, b: float, hull: np.ndarray, eyes,
             cfg: PerceptionConfig) -> bool:
    """Whether something rests on the surface at ``r.z`` (band ``b``) inside ``hull``: a cluster
    (``cfg.cluster_radius``) of at least ``cfg.min_object_points`` points higher than the band and
    ``cfg.rest_noise_sigmas`` depth-noise sigmas at its range, farther than ``cfg.rim_width`` inside the
    outline (a backrest or a panel rises from the rim), whose lowest points (2nd percentile) lie within
    ``cfg.covered_base_band`` over that (its base on the surface), and of an object's size (at most
    ``cfg.max_object_extent`` across: not the furniture's own body rising from a patch low on its face)."""
    lo = r.z + max(b, cfg.rest_noise_sigmas * depth_noise(p[r.idx], eyes, cfg.noise_k))
    cand = np.flatnonzero((z > lo) & (z < r.z + cfg.max_headroom))
    if len(cand) < cfg.min_object_points:
        return False
    cand = cand[inside_convex(hull, p[cand, :2], margin=0.0)]
    cand = cand[boundary_distance(hull, p[cand]) >= cfg.rim_width] if len(cand) else cand
    if len(cand) < cfg.min_object_points:
        return False
    lab = _clusters(p[cand], cfg.cluster_radius)
    for j in np.flatnonzero(np.bincount(lab) >= cfg.min_object_points):
        q = p[cand[lab == j]]
        if float(np.percentile(q[:, 2], 2)) < lo + cfg.covered_base_band and \
                np.ptp(q[:, :2], axis=0).max() <= cfg.max_object_extent:
            return True
    return False

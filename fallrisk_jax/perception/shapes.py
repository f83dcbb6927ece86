"""Stage 5 helper, the shape of an object's footprint: an upright cylinder from the visible arc of its side.

A scan shows an object's near side; its points are displaced along the sensor's rays by the depth noise
(sigma ``noise_k x range^2``, 1-2.5 cm at 2.5-4 m). The hull of such points is wider than the object by a few
sigmas in every direction a sensor looked from, and a box drawn around it is wider still: the engine then
reads a wider base (harder to tip) and an edge distance too short (easier to slide off). An upright cylinder
(a mug, a bottle, a vase) has every point of its side at one distance r from its axis, so a circle fitted
to the side points' xy by their distances (``fit_circle``) recovers the axis and r from the visible arc
alone: the noise scatters the points on both sides of the circle, not outward only. ``cylinder`` decides
whether the object is one (``PerceptionConfig.cyl_*``).
"""
from __future__ import annotations

import math

import numpy as np

from fallrisk_jax.perception.config import PerceptionConfig


def fit_circle(xy: np.ndarray, iters: int = 20) -> tuple[float, float, float, np.ndarray] | None:
    """(cx, cy, r, residuals [N]) of the circle through the points ``xy`` [N, 2] (m) by their distances
    (Gauss-Newton from the algebraic fit), or None when the points do not fix one (collinear)."""
    if len(xy) < 5:
        return None
    x, y = xy[:, 0], xy[:, 1]
    a = np.stack([2.0 * x, 2.0 * y, np.ones(len(xy))], axis=1)
    sol, _, rank, _ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    if rank < 3:
        return None
    cx, cy = float(sol[0]), float(sol[1])
    r2 = float(sol[2]) + cx * cx + cy * cy
    if not r2 > 0:
        return None
    r = math.sqrt(r2)
    for _ in range(iters):
        v = xy - (cx, cy)
        d = np.linalg.norm(v, axis=1)
        u = v / np.maximum(d, 1e-9)[:, None]
        # residual d - r; its gradient in (cx, cy, r) is (-ux, -uy, -1)
        step = np.linalg.lstsq(np.c_[u, np.ones(len(xy))], d - r, rcond=None)[0]
        cx, cy, r = cx + float(step[0]), cy + float(step[1]), r + float(step[2])
        if not (np.isfinite(r) and r > 0):
            return None
        if np.abs(step).max() < 1e-6:
            break
    res = np.linalg.norm(xy - (cx, cy), axis=1) - r
    return cx, cy, r, res


def _robust_sigma(res: np.ndarray) -> float:
    """1.4826 x the median absolute deviation from 0 (a Gaussian's sigma)."""
    return 1.4826 * float(np.median(np.abs(res)))


def arc_span_deg(xy: np.ndarray, cx: float, cy: float) -> float:
    """Degrees of the circle around (cx, cy) the points ``xy`` cover (360 minus the widest empty gap)."""
    ang = np.sort(np.degrees(np.arctan2(xy[:, 1] - cy, xy[:, 0] - cx)))
    if len(ang) < 2:
        return 0.0
    gaps = np.diff(np.r_[ang, ang[0] + 360.0])
    return float(360.0 - gaps.max())


def layer_share(z: np.ndarray, width: float) -> float:
    """The largest share of the heights ``z`` [N] (m) within one slab ``width`` (m) thick."""
    zs = np.sort(z)
    return float(np.max(np.searchsorted(zs, zs + width, side="right") - np.arange(len(zs))) / len(zs))


def rect_spread(xy: np.ndarray, step_deg: float = 3.0) -> float:
    """The robust spread (m) of the points ``xy`` [N, 2] about the sides of the rectangle that fits them best
    (over yaws ``step_deg`` apart; the sides at the 2nd and 98th percentiles along each axis): a box's side
    points lie on its rectangle, a cylinder's stray from it by up to 0.29 r at the corners."""
    c = xy - xy.mean(axis=0)
    best = math.inf
    for yaw in np.radians(np.arange(0.0, 90.0, step_deg)):
        loc = c @ np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        lo, hi = np.percentile(loc, [2, 98], axis=0)
        d = np.minimum(np.abs(loc - lo), np.abs(loc - hi)).min(axis=1)
        best = min(best, _robust_sigma(d))
    return best


def cylinder(q: np.ndarray, z_base: float, noise: float, cfg: PerceptionConfig) -> tuple | None:
    """(cx, cy, r, stats) of the upright cylinder whose side the object's points ``q`` [N, 3] (engine frame,
    resting at ``z_base``) show, or None.

    Side points: those over ``z_base`` + ``cfg.cyl_top_gap`` and under the top (95th percentile height)
    less ``cfg.cyl_top_gap`` and 2 ``noise``: a top face seen from above lies inside the circle. The circle
    is fitted to them, then again to the points within 2.5 robust sigmas of it (``cfg.cyl_fit_rounds``
    times: scattered points). It is a cylinder when at least ``cfg.cyl_min_points`` side points remain,
    they cover ``cfg.cyl_min_arc_deg`` of it (a shorter arc does not fix the centre), r is between 2
    ``cfg.voxel`` and half ``cfg.max_object_extent``, and the circle explains them at least as well as a
    rectangle does: the robust spread of their distances to it is at most that about the best rectangle's
    sides (``rect_spread``; the depth noise adds to both alike, so the comparison needs no noise model), and
    the arc's chord, 2 r sin(min(span, 180 deg) / 2), is no wider than the points (their 2nd-98th percentile
    extent along x or y, plus 4 noise sigmas and a voxel).
    No more than ``cfg.cyl_max_layer`` of the side points may lie in one horizontal slab 2 noise sigmas and a
    voxel thick (``layer_share``): an upright cylinder's side spreads over the band's heights, while a flat
    face inside the band (the top of a low object in a segment that reaches higher) is one layer.
    ``noise`` (m): the depth-noise sigma at the object's range (the side band's top is kept 2 sigmas under
    its top)."""
    if len(q) < cfg.cyl_min_points:
        return None
    top = float(np.percentile(q[:, 2], 95))
    gap = cfg.cyl_top_gap
    side = q[(q[:, 2] > z_base + gap) & (q[:, 2] < top - gap - 2.0 * noise)]
    if len(side) < cfg.cyl_min_points:
        return None
    xy = side[:, :2]
    fit = fit_circle(xy)
    for _ in range(cfg.cyl_fit_rounds):
        if fit is None:
            return None
        keep = np.abs(fit[3]) <= 2.5 * max(_robust_sigma(fit[3]), 0.5 * cfg.voxel)
        if keep.sum() < cfg.cyl_min_points:
            return None
        xy = xy[keep]
        fit = fit_circle(xy)
    if fit is None:
        return None
    cx, cy, r, res = fit
    spread = _robust_sigma(res)
    span = arc_span_deg(xy, cx, cy)
    stats = {"r": r, "spread": spread, "span": span, "n": len(xy), "rect": rect_spread(xy),
             "layer": layer_share(side[:, 2], 2.0 * noise + cfg.voxel)}
    if stats["layer"] > cfg.cyl_max_layer:  # the side band is mostly one flat face: a low object's top
        return None
    if not 2.0 * cfg.voxel < r < 0.5 * cfg.max_object_extent:
        return None
    if span < cfg.cyl_min_arc_deg or spread > stats["rect"]:
        return None
    # the arc's chord: points covering span degrees of a circle of radius r are 2 r sin(span / 2) across
    # (2r from a half circle on); a circle much wider than its points (a flat face's) is not their surface
    ext = float(np.ptp(np.percentile(xy, [2, 98], axis=0), axis=0).max())
    if 2.0 * r * math.sin(math.radians(min(span, 180.0)) / 2.0) > ext + 4.0 * noise + cfg.voxel:
        return None
    return cx, cy, r, stats

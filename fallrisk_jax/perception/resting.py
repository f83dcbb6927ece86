"""Stage 4b, what each segment rests on: a segment whose points leave an empty height gap above its support
does not stand on that support.

An object at rest touches what holds it. A segment found on a support (``segment._segment``) whose points,
binned by height over the support, leave a gap of at least ``cfg.rest_gap`` with no points (at most
``cfg.rest_gap_points`` per ``cfg.rest_bin`` bin: depth noise) between a lower and an upper part (a piece in
its own right: ``cfg.piece_factor`` x ``cfg.min_object_points`` points) is two things when the scan shows a
board at the upper part's base: points in no segment at that height over the board below, spanning
``cfg.min_support_extent`` (``board_seen``). Then the upper part does not touch the support and rests on that
board, which the sensors saw edge-on (a board near the sensors' height gives few upward-facing points): the
boards of one shelf share its side panels, so the hidden board takes the outline of the board below, at the
upper part's base height. Without such a board the gap is inside one thing (the clear middle of a bottle,
its cap seen above its label) and the segment is left as it is. The lower part is judged on its own: an
object when it is large enough (``cfg.piece_factor`` x ``cfg.min_object_points``) and not a strip along the
board's outline (``cfg.edge_hug`` of it within ``cfg.rim_width``: a side or back panel's face), else
furniture. Upper parts over one board within ``cfg.rest_board_tol`` of each other share one hidden board.
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from fallrisk_jax.geom2d import inside_convex
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _edge_hugging, _min_area_rect

log = logging.getLogger(__name__)


def height_gap(z: np.ndarray, z0: float, cfg: PerceptionConfig) -> float | None:
    """The height splitting ``z`` (points over a support at ``z0``) at its widest empty gap of at least
    ``cfg.rest_gap`` above the lowest occupied bin, or None."""
    b = cfg.rest_bin
    edges = np.arange(z0, z.max() + b, b)
    if len(edges) < 3:
        return None
    h, _ = np.histogram(z, edges)
    occ = np.flatnonzero(h > cfg.rest_gap_points)
    if len(occ) < 2:
        return None
    runs = np.diff(occ) - 1  # empty bins between consecutive occupied ones
    k = int(np.argmax(runs))
    if runs[k] * b < cfg.rest_gap - 1e-9:
        return None
    return float(edges[occ[k] + 1])


def board_seen(q: np.ndarray, z: float, hull: np.ndarray, cfg: PerceptionConfig) -> bool:
    """Whether the points ``q`` (in no segment) show a board edge-on at height ``z`` over the outline ``hull``
    of the board below: ``cfg.min_region_points`` of them within ``cfg.rest_board_band`` of ``z`` inside the
    outline, spanning ``cfg.min_support_extent`` (a board's front edge or its top seen at a grazing angle)."""
    m = (np.abs(q[:, 2] - z) < cfg.rest_board_band) & inside_convex(hull, q[:, :2], margin=0.0)
    if m.sum() < cfg.min_region_points:
        return False
    _, _, sx, sy, _ = _min_area_rect(q[m, :2])
    return max(sx, sy) >= cfg.min_support_extent


def split_unsupported(p: np.ndarray, objects_pts: list, supports: list, cfg: PerceptionConfig):
    """(objects [(point indices, support index)], supports with the hidden boards appended, indices of those
    boards in it). ``supports``: the ``supports._Region`` list of ``_segment`` (not changed in place)."""
    out: list = []
    floating: list = []  # (upper part, its base height, the support below)
    free = np.ones(len(p), bool)  # points in no segment: furniture, boards' edges, walls
    for c, _ in objects_pts:
        free[c] = False
    for c, si in objects_pts:
        if si < 0:
            out.append((c, si))
            continue
        r = supports[si]
        z = p[c, 2]
        cut = height_gap(z, r.z, cfg)
        lo, hi = c[z < cut] if cut is not None else c[:0], c[z >= cut] if cut is not None else c
        if cut is None or len(hi) < cfg.piece_factor * cfg.min_object_points:  # a piece in its own right
            out.append((c, si))
            continue
        base = float(np.percentile(p[hi, 2], 2))
        if not board_seen(p[free], base, r.hull, cfg):  # a gap inside one thing (a clear bottle's middle)
            out.append((c, si))
            continue
        keep_lo = len(lo) >= cfg.piece_factor * cfg.min_object_points and \
            _edge_hugging(p[lo], r.hull, cfg.rim_width) <= cfg.edge_hug
        log.debug("support %d: segment of %d points split at %.3f m (lower %d kept %s, upper %d, base %.3f)",
                  si, len(c), cut, len(lo), keep_lo, len(hi), base)
        if keep_lo:
            out.append((lo, si))
        floating.append((hi, base, si))
    boards: list = []  # (support below, [bases], [object slots in out])
    for hi, base, si in sorted(floating, key=lambda f: f[1]):
        for b in boards:
            if b[0] == si and abs(np.median(b[1]) - base) < cfg.rest_board_tol:
                b[1].append(base)
                b[2].append(len(out))
                break
        else:
            boards.append((si, [base], [len(out)]))
        out.append((hi, si))
    supports = list(supports)
    new = []
    for si, bases, slots in boards:
        r = supports[si]
        supports.append(replace(r, z=float(np.median(bases))))
        new.append(len(supports) - 1)
        for k in slots:
            out[k] = (out[k][0], len(supports) - 1)
    return out, supports, new

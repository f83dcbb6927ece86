"""Stage 4, segmentation: objects on every support (top down) and on the floor, flat things by colour;
labels."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from fallrisk_jax.geom2d import inside_convex, polygon_area, rect_polygon
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import (
    _below_share,
    _high_rim,
    _is_panel,
    _lift_onto_boards,
    _nothing_below,
    _resting_shape,
    _slab,
    _sparse,
    _split_rim,
    _structure_tops,
    _wall_cells,
    on_panel,
)
from fallrisk_jax.perception.geometry import (
    _clusters,
    _edge_hugging,
    _min_area_rect,
    depth_noise,
    unique_cells,
)
from fallrisk_jax.perception.heightmap import _height_objects, _merge_fragments
from fallrisk_jax.perception.supports import _top_board_outline

log = logging.getLogger(__name__)


FURNITURE_LABEL = -1


FLOOR_LABEL = -2


UNSEEN_SUPPORT = -2  # support index of an object held by something the scan does not show (-1: the floor)


INVALID_LABEL = -3


@dataclass
class Segmentation:
    """Per-point labels of the input cloud: object index (into ``SceneSpec.objects``) >= 0,
    -1 furniture/other, -2 floor, -3 invalid (NaN). ``names[i]`` is object i's name; ``engine_points`` the
    cloud in the engine frame."""

    labels: np.ndarray  # [N] int32
    names: list
    engine_points: np.ndarray | None = None  # [N, 3] float32 (NaN where invalid)
    timings: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    n_points: list = field(default_factory=list)  # [K] input points labelled with object i
    seen_fraction: list = field(default_factory=list)  # [K] share of object i's completed surface seen


def _continue_into(p: np.ndarray, c: np.ndarray, extra: np.ndarray, radius: float) -> np.ndarray:
    """The object ``c`` (point indices) with the points of ``extra`` that connect to it through chains of
    points closer than ``radius`` and lie no higher than its own top: the rest of an object that the search
    region cut off."""
    if len(extra) == 0:
        return c
    extra = extra[p[extra, 2] <= p[c, 2].max() + 0.01]
    if len(extra) == 0:
        return c
    allp = np.concatenate([c, extra])
    lab = _clusters(p[allp], radius)
    keep = np.isin(lab[len(c):], np.unique(lab[: len(c)]))
    return np.concatenate([c, extra[keep]])


def _chroma(col: np.ndarray) -> np.ndarray:
    """[N, 2] chromaticity (r, g over r + g + b): colour without brightness, so that a shadow on a support
    reads as the support's colour."""
    return col[:, :2] / np.maximum(col.sum(axis=1, keepdims=True), 1e-3)


def _colour_objects(p: np.ndarray, sup: np.ndarray, col: np.ndarray | None, cfg: PerceptionConfig) -> list:
    """Flat things lying on a support (a magazine, a sheet of paper): too thin for the depth noise to tell
    from the support's top, but of a clearly different colour. Among the support's points (``sup``, in its
    height band), those whose chromaticity is more than ``min_chroma`` off the support's saturation axis (the
    line from grey through the support's median chromaticity: shade, highlights and a fabric's sheen change
    the saturation of the support's own colour, not its hue; an orange thing on a beige top goes unseen),
    clustered (``cfg.cluster_radius``), become objects when a cluster is of object size: a footprint of
    at least ``min_area`` and at most ``cfg.max_object_extent`` across, filling at least ``min_fill`` of its
    rectangle (a compact sheet, not a stripe of edge colour or a scatter of pattern). Nothing without colour.
    Returns [point indices]. (``min_chroma`` etc. are ``cfg.colour_min_chroma``, ``colour_min_area``,
    ``colour_min_fill``.)"""
    min_chroma, min_area, min_fill = cfg.colour_min_chroma, cfg.colour_min_area, cfg.colour_min_fill
    if col is None or len(sup) < cfg.piece_factor * cfg.min_object_points:
        return []
    ch = _chroma(col[sup])
    med = np.median(ch, axis=0)
    axis = med - 1.0 / 3.0  # the support's saturation axis: from grey through its own chromaticity
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.array([1.0, 0.0])
    d = ch - med
    off = np.abs(d @ np.array([-axis[1], axis[0]])) > min_chroma  # across the axis: another hue
    cand = sup[off]
    if len(cand) < cfg.piece_factor * cfg.min_object_points:
        return []
    lab = _clusters(p[cand], cfg.cluster_radius)
    out = []
    for j in np.unique(lab):
        c = cand[lab == j]
        if len(c) < cfg.piece_factor * cfg.min_object_points:
            continue
        _, _, sx, sy, _ = _min_area_rect(p[c, :2])
        cells = len(unique_cells(np.floor(p[c, :2] / cfg.obj_cell).astype(np.int64))) * cfg.obj_cell ** 2
        if max(sx, sy) > cfg.max_object_extent or min(sx, sy) < cfg.min_object_extent or cells < min_area or \
                cells < min_fill * sx * sy:
            continue
        out.append(c)
    return out


def _segment(p: np.ndarray, supports: list, floor, cfg: PerceptionConfig, eyes: np.ndarray | None = None,
             col: np.ndarray | None = None):
    """Objects on every support (top down) and on the floor; returns (objects [(idx, si)], support mask,
    floor mask, panel xy per support). ``eyes``: sensor positions (engine frame) when known; ``col``: the
    points' colours (0-1) when the cloud has them."""
    nv = len(p)
    taken = np.zeros(nv, bool)
    support_pt = np.zeros(nv, bool)
    objects_pts: list = []
    panels: list = [[] for _ in supports]
    lines: list = []  # the panels found: (_slab of its points, z_lo, z_hi)

    def noise(q):  # m, the depth-noise sigma at the points q (0: no sensor known)
        return depth_noise(q, eyes, cfg.noise_k)
    z = p[:, 2]
    order = sorted(range(len(supports)), key=lambda i: -supports[i].z)
    boards: list = []  # the supports done so far (higher ones): (index, height, hull, band)
    head = []
    for _i, r in enumerate(supports):
        hz = cfg.max_headroom
        for s in supports:
            m = cfg.board_overlap_margin
            if s.z > r.z + cfg.board_gap and (inside_convex(s.hull, r.hull, margin=-m).any()
                                     or inside_convex(r.hull, s.hull, margin=-m).any()
                                     or inside_convex(r.hull, p[s.idx[:: max(1, len(s.idx) // 300)], :2],
                                                       margin=cfg.board_overlap_margin).any()):
                hz = min(hz, s.z - r.z - cfg.board_thickness)  # below the board above (thickness + noise)
        head.append(hz)
    outline = [_top_board_outline(p, supports, i, cfg) if head[i] >= cfg.max_headroom else r.hull
               for i, r in enumerate(supports)]
    for si in order:
        r = supports[si]
        band = max(cfg.plane_tol, cfg.band_sigmas * r.sigma)
        below_only = eyes is not None and len(eyes) > 0 and bool((eyes[:, 2] < r.z).all())
        zl = z > r.z - band
        pool = np.flatnonzero(zl & (z < r.z + head[si]) & ~taken)
        cand = pool
        # the support's seen outline misses what objects hide (an object at a corner cuts the corner off the
        # hull): look a little wider, and accept a component outside the outline only when nothing of the
        # furniture continues below it (a neighbouring chair back or panel does)
        # an open top (nothing above it: a table, a counter) is rectangular more often than not: an object
        # hiding a whole corner of it lies within the rectangle of the seen outline even where it is beyond
        # the search margin of the outline (in a shelf the panels bound the boards)
        rect = rect_polygon(*_min_area_rect(r.hull)) if head[si] >= cfg.max_headroom else r.hull
        in_search = inside_convex(outline[si], p[cand, :2], margin=-cfg.support_search) | \
            inside_convex(rect, p[cand, :2], margin=-cfg.support_margin)
        cand = cand[in_search]
        # just past the search region, above the band: where an object accepted on an open top continues (it
        # overhangs the hidden edge)
        past = pool[~in_search & (z[pool] > r.z + band)] if head[si] >= cfg.max_headroom else pool[:0]
        past = past[inside_convex(rect, p[past, :2], margin=-cfg.support_search)]
        inside = inside_convex(r.hull, p[cand, :2], margin=-cfg.board_overlap_margin)
        sup = cand[inside & (np.abs(z[cand] - r.z) < band)]
        wall = _wall_cells(p, cand, r.z, band, cfg.obj_cell,
                           head[si] if head[si] < cfg.max_headroom else None, cfg)
        if head[si] < cfg.max_headroom:
            wall |= _high_rim(p, cand, r, r.z + head[si] - cfg.high_rim_gap, cfg.obj_cell, cfg.rim_width)
        comps = _merge_fragments(p, _height_objects(p, cand[~wall], r.z, r.sigma, r.ref, cfg), r.z, cfg)
        comps = _split_rim(p, comps, r.hull, cfg)
        comps, lifted, faces = _lift_onto_boards(p, comps, r.z, boards, cfg)
        for c in faces:  # the front or side of the furniture holding the board
            taken[c] = True
        for sj in sorted({sj for _, sj in lifted}):  # the pieces lifted onto one board, clustered afresh
            pts_l = np.concatenate([x for x, sk in lifted if sk == sj])
            lab_l = _clusters(p[pts_l], cfg.cluster_radius)
            for j in np.unique(lab_l):
                c = pts_l[lab_l == j]
                q = p[c]
                if len(c) < cfg.min_object_points or np.ptp(q[:, :2], axis=0).max() > cfg.max_object_extent \
                        or _sparse(q, cfg) or _is_panel(q, supports[sj].z, cfg, noise(q)):
                    taken[c] = True
                    continue
                objects_pts.append((c, sj))
                taken[c] = True
        in_obj = np.zeros(nv, bool)
        for c in comps:
            q = p[c]
            ext = np.ptp(q[:, :2], axis=0).max()
            if len(c) < cfg.min_object_points:
                continue
            # footprint: cells holding a few points (depth noise scatters single points far along the rays)
            _, fc = unique_cells(np.floor(q[:, :2] / cfg.grid).astype(np.int64), return_counts=True)
            foot = int((fc >= 3).sum()) * cfg.grid ** 2
            big = foot > cfg.big_share * max(r.area, polygon_area(r.hull)) or \
                (ext > cfg.big_extent and q[:, 2].max() > r.z + head[si] - cfg.big_top_gap)
            # a piece of a back or side panel: reaching up to the board above, along the board's outline or
            # outside it
            hug = _edge_hugging(q, r.hull, cfg.rim_width)
            wallpiece = head[si] < cfg.max_headroom and \
                q[:, 2].max() > r.z + head[si] - cfg.wallpiece_top_gap and \
                (hug > cfg.wallpiece_hug or
                 inside_convex(r.hull, q[:, :2], margin=0.0).mean() < cfg.wallpiece_inside)
            # the board's own front edge (a board seen from below and above at once reads a little low), or on
            # a board that every sensor saw from below, its underside's noise reaching into the board
            edge = q[:, 2].max() - r.z < cfg.edge_height and hug > cfg.edge_hug or \
                (below_only and q[:, 2].max() - r.z < cfg.min_height_seen_from_below)
            # in a shelf (a board above), something the scan shows continuing under the board (a panel, a
            # post) passes the board level
            through = head[si] < cfg.max_headroom and \
                _below_share(p, q, r.z, band + cfg.through_gap, cfg.obj_cell, cfg) > cfg.through_share
            panel = _is_panel(q, r.z, cfg, noise(q))
            if panel or ext > cfg.max_object_extent or big or _sparse(q, cfg) or wallpiece or edge or through:
                if log.isEnabledFor(logging.DEBUG):
                    log.debug("furniture on support %d: n %d xy %s z %.3f-%.3f panel %s ext %.2f big %s "
                              "sparse %s wall %s edge %s through %s foot %.3f area %.3f", si, len(c),
                              np.round(q[:, :2].mean(axis=0), 2), q[:, 2].min(), q[:, 2].max(),
                              panel, ext, big, _sparse(q, cfg), wallpiece, edge, through,
                              foot, max(r.area, polygon_area(r.hull)))
                if panel:
                    panels[si].append(q[:, :2])
                    lines.append((*_slab(q), float(q[:, 2].min()), float(q[:, 2].max())))
                taken[c] = True
                continue
            # an object mostly outside the support is something else (a neighbouring piece of furniture),
            # unless it reaches over the outline and nothing continues below it
            near_m = inside_convex(outline[si], q[:, :2], margin=-cfg.support_margin) | \
                inside_convex(rect, q[:, :2], margin=-cfg.support_margin)
            near = float(near_m.mean())
            ins = (inside_convex(r.hull, q[near_m, :2], margin=0.0)
                   | inside_convex(rect, q[near_m, :2], 0.0)).mean() if near_m.any() else 0.0
            # on an open top, something with its centre over the top's rectangle (within the margin by which
            # the seen outline falls short of the edges) rests there, over a corner it hides or overhanging an
            # edge (the top's side face or a leg continues below that part), unless it runs along the outline
            # (a backrest) or the scan shows a structure continuing below nearly all of it
            below = _below_share(p, q, r.z, band, cfg.obj_cell, cfg) if ins < cfg.inside_share else 0.0
            over = head[si] >= cfg.max_headroom and below < cfg.over_below_share and \
                _edge_hugging(q, r.hull, cfg.rim_width) < cfg.over_hug and \
                inside_convex(rect, q[:, :2].mean(axis=0)[None], margin=-cfg.support_margin)[0]
            if ins < cfg.inside_share and not over and \
                    (near < cfg.near_share or below > cfg.outside_below_share):
                log.debug("reject on support %d: n %d xy %s mostly outside", si, len(c),
                          np.round(q[:, :2].mean(axis=0), 2))
                continue
            if len(past):
                c = _continue_into(p, c, past[~taken[past]], cfg.cluster_radius)
            objects_pts.append((c, si))
            taken[c] = True
            in_obj[c] = True
        sup = sup[~in_obj[sup]]
        for c in _colour_objects(p, sup, col, cfg):
            objects_pts.append((c, si))
            taken[c] = True
            in_obj[c] = True
        sup = sup[~in_obj[sup]]
        support_pt[sup] = True
        taken[sup] = True
        boards.append((si, r.z, r.hull, band))
        boards.sort(key=lambda b: b[1])
    # the floor
    floor_sigma = floor.sigma
    band = max(cfg.plane_tol, cfg.band_sigmas * floor_sigma)
    cand = np.flatnonzero(~taken & (z > -band) & (z < cfg.max_headroom))
    comps = _height_objects(p, cand, 0.0, floor_sigma, floor.ref, cfg)
    in_obj = np.zeros(nv, bool)
    struct_top = _structure_tops(p, band, cfg) if comps else None
    for c in comps:
        q = p[c]
        if len(c) < cfg.min_object_points:
            continue
        ext = np.ptp(q[:, :2], axis=0).max()
        zmax = q[:, 2].max()
        # a part of something taller or much larger it is joined to: a table's feet, a chair's star base and
        # casters
        base = float(np.percentile(q[:, 2], 2))
        if base > cfg.min_unseen_support_height and len(c) >= cfg.piece_factor * cfg.min_object_points and \
                _resting_shape(q, base, cfg) and \
                _nothing_below(p, q, band, base, cfg.obj_cell, cfg.hidden_top_below_share):
            # held above the floor by something the scan does not show (a table hidden behind other furniture)
            in_obj[c] = True
            objects_pts.append((c, UNSEEN_SUPPORT))
            continue
        lab, cnt = np.unique(struct_top[2][c], return_counts=True)
        main = lab[np.argmax(np.where(lab >= 0, cnt, 0))]
        tall = bool(struct_top[0][main] > zmax + cfg.tall_structure_rise or
                    (struct_top[1][main] > cfg.tall_structure_extent
                     and ext < cfg.tall_structure_share * struct_top[1][main]))
        if ext > cfg.max_object_extent or zmax > cfg.max_floor_object_height or \
                _is_panel(q, 0.0, cfg, noise(q)) or _sparse(q, cfg) or tall:
            in_obj[c] = True  # furniture
            continue
        under = False
        # under a table or in a shelf: a leg or furniture part (a narrow one, further down)
        for r in supports:
            reach = cfg.under_reach_narrow if ext < cfg.under_narrow else cfg.under_reach
            if zmax > r.z - reach and \
                    inside_convex(r.hull, q[:, :2], margin=-cfg.under_margin).mean() > cfg.under_share:
                under = True
                break
            # a leg: narrow, from the floor up to the support's height, at the support's seen outline (a
            # chair's or a table's leg stands at the corner the seen outline cuts off): it carries the support
            if ext < cfg.under_narrow and abs(zmax - r.z) < cfg.leg_top_tol and \
                    inside_convex(r.hull, q[:, :2], margin=-cfg.support_search).mean() > cfg.leg_share:
                under = True
                break
        in_obj[c] = True
        if not under:
            objects_pts.append((c, -1))
    is_floor = np.zeros(nv, bool)
    is_floor[cand[~in_obj[cand] & (np.abs(z[cand]) < band)]] = True
    # in a shelf (a board above), a piece of a back or side panel found on some board, cut off by what stands
    # in front of it: furniture (its points keep the furniture label)
    objects_pts = [(c, si) for c, si in objects_pts if not (
        si >= 0 and head[si] < cfg.max_headroom and on_panel(p[c], lines, noise(p[c]), cfg))]
    if eyes is not None and len(eyes):  # beyond the sensor's useful range the depth noise makes shapes up
        objects_pts = [(c, si) for c, si in objects_pts
                       if np.linalg.norm(eyes - p[c].mean(axis=0), axis=1).min() <= cfg.max_object_range]
    return objects_pts, support_pt, is_floor, panels

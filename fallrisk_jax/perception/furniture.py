"""Stage 4b, furniture or object: panels, walls, rims, structures passing a board, boards a component climbs,
hidden tops, blocked support edges."""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from fallrisk_jax.geom2d import boundary_distance, inside_convex, rect_polygon
from fallrisk_jax.perception.clean import voxel_downsample
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import (
    _clusters,
    _find,
    _hull,
    _min_area_rect,
    _outline,
    _principal_extents,
    _replace_owner,
    _simplify_convex,
    _to_input_list,
    rows_lookup,
    unique_cells,
)
from fallrisk_jax.scene.spec import FLOOR, FLOOR_HALF_EXTENT, Furniture, Solid, Surface


def _high_rim(p: np.ndarray, cand: np.ndarray, r, z_high: float, cs: float,
              rim_width: float = 0.03) -> np.ndarray:
    """[len(cand)] bool: candidates in ``cs`` cells on or beyond the rim of board ``r`` (outside its outline
    shrunk by 3 cm) that reach ``z_high`` (near the top of the search, under the board above): a back or side
    panel rising to the next board, seen only from the front (the board hides it below)."""
    if len(cand) == 0:
        return np.zeros(0, bool)
    kc = np.floor(p[cand, :2] / cs).astype(np.int64)
    keys, inv = unique_cells(kc, return_inverse=True)
    inv = inv.ravel()
    top = np.full(len(keys), -np.inf)
    np.maximum.at(top, inv, p[cand, 2])
    rim = ~inside_convex(r.hull, (keys + 0.5) * cs, margin=rim_width)
    return (rim & (top > z_high))[inv]


def _wall_cells(p: np.ndarray, cand: np.ndarray, z0: float, band: float, cs: float, head: float | None,
                cfg: PerceptionConfig) -> np.ndarray:
    """[len(cand)] bool: candidates in ``cs`` xy cells that a vertical structure runs through, i.e. cells with
    points both just below the support's board (under its noise band) and just above it: side and back panels
    pass the boards, an object standing on a board has only the board (and empty space) below it.

    ``head``: the clearance to the board above (None: nothing above). A panel runs on up to that board; the
    front face of a counter or table under an object standing at its edge stops at the top, so without a board
    above nothing is a wall, and a line of such cells is one only where the structure reaches the board
    above."""
    if head is None:
        return np.zeros(len(cand), bool)
    z = p[:, 2]
    lo = np.flatnonzero((z < z0 - band - cfg.wall_gap) & (z > z0 - band - cfg.wall_reach))
    if len(lo) == 0 or len(cand) == 0:
        return np.zeros(len(cand), bool)
    zc = z[cand]
    hi = cand[(zc > z0 + band + cfg.wall_gap) & (zc < z0 + band + cfg.wall_reach)]
    if len(hi) == 0:
        return np.zeros(len(cand), bool)
    k_lo = unique_cells(np.floor(p[lo, :2] / cs).astype(np.int64))
    k_hi = unique_cells(np.floor(p[hi, :2] / cs).astype(np.int64))
    kk = k_hi[rows_lookup(k_hi, k_lo) >= 0]  # the cells with both, in lexicographic order
    if len(kk) == 0:
        return np.zeros(len(cand), bool)
    # a panel is a line of such cells; a support's edge face under an object at the edge is as short as the
    # object
    from scipy import ndimage

    g = kk - kk.min(axis=0)
    img = np.zeros(tuple(g.max(axis=0) + 1), bool)
    img[g[:, 0], g[:, 1]] = True
    lab, n = ndimage.label(img, structure=np.ones((3, 3)))
    lk = lab[g[:, 0], g[:, 1]]
    kc = np.floor(p[cand, :2] / cs).astype(np.int64)
    # the highest candidate per line cell: a panel reaches the board above
    at = rows_lookup(kc, kk)
    ln = np.where(at >= 0, lk[np.maximum(at, 0)], 0).astype(np.int64)
    ztop = np.full(n + 1, -np.inf)
    np.maximum.at(ztop, ln, zc)
    long_ = [j for j in range(1, n + 1) if np.ptp(g[lk == j], axis=0).max() * cs + cs >= cfg.wall_min_length
             and ztop[j] > z0 + head - cfg.wall_top_gap]
    return np.isin(ln, long_) & (ln > 0)


def _cells_with_points_between(p: np.ndarray, q: np.ndarray, z_lo: float, z_hi: float, cs: float) -> float:
    """Share of the ``cs`` xy cells of the points ``q`` that hold a scan point ``p`` with
    ``z_lo < z < z_hi``."""
    kq = unique_cells(np.floor(q[:, :2] / cs).astype(np.int64))
    lo_q, hi_q = kq.min(axis=0), kq.max(axis=0)
    z = p[:, 2]
    m = (z < z_hi) & (z > z_lo)
    m &= (p[:, 0] >= lo_q[0] * cs) & (p[:, 0] < (hi_q[0] + 1) * cs) & (p[:, 1] >= lo_q[1] * cs) & \
        (p[:, 1] < (hi_q[1] + 1) * cs)
    if not m.any():
        return 0.0
    kb = set(map(tuple, np.floor(p[m, :2] / cs).astype(np.int64).tolist()))
    return float(np.mean([tuple(k) in kb for k in kq.tolist()]))


def _below_share(p: np.ndarray, q: np.ndarray, z0: float, band: float, cs: float,
                 cfg: PerceptionConfig) -> float:
    """Share of the ``cs`` xy cells of the points ``q`` under which scan points continue below the support's
    board (between ``band`` + ``cfg.below_gap`` and ``cfg.below_depth`` under its height): a structure passing
    the board level."""
    depth = min(cfg.below_depth, z0 - cfg.below_floor_clearance)  # not the floor under a bottom board
    return _cells_with_points_between(p, q, z0 - depth, z0 - band - cfg.below_gap, cs)


def _sparse(q: np.ndarray, cfg: PerceptionConfig) -> bool:
    """Too few points for its extent: seen from the side (the vertical plane through its longest horizontal
    axis), an object's surface covers most of its bounding box; fragments of panels, legs and backrests seen
    through gaps between other things cover little of theirs."""
    cs = cfg.voxel
    xy = q[:, :2] - q[:, :2].mean(axis=0)
    if len(q) < 3:
        return True
    _, vec = np.linalg.eigh(np.cov(xy.T))
    u = xy @ vec[:, 1]
    cells = np.unique(np.stack([np.floor(u / cs), np.floor(q[:, 2] / cs)], axis=1), axis=0)
    box = (np.ptp(u) / cs + 1.0) * (np.ptp(q[:, 2]) / cs + 1.0)
    return len(cells) / box < cfg.min_side_coverage


def _is_panel(q: np.ndarray, z0: float, cfg: PerceptionConfig, noise: float = 0.0) -> bool:
    """A thin vertical slab: a panel, or a backrest (wide, thin for its width, tall). ``noise``: the
    depth-noise sigma (m) at the points' range (0: none known). Depth noise spreads a flat face along the
    sight lines, so a panel seen from afar is as thick as its noise makes it: the slab's thickness is also
    taken robustly (``_slab``: the 5-95 percentile spread across it) and allowed ``cfg.panel_noise_sigmas``
    sigmas more."""
    e = _principal_extents(q)
    h = q[:, 2].max() - z0
    panel = e[0] < cfg.panel_thickness and e[1] > cfg.panel_width
    if not panel and noise > 0 and len(q) >= 3:
        _, _, half, thick = _slab(q)
        panel = thick < cfg.panel_thickness + cfg.panel_noise_sigmas * noise and 2 * half > cfg.panel_width
    return bool((panel and h > cfg.panel_height) or
                (e[0] < cfg.backrest_aspect * e[1] and e[1] > cfg.backrest_width and h > cfg.backrest_height))


def _slab(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The vertical slab of the points ``q`` [N, 3] (N >= 3): (centre xy [2], unit direction along it [2],
    half-length (m, the 5-95 percentile spread along it, halved), thickness (m, the 5-95 percentile spread
    across it))."""
    xy = q[:, :2]
    c = np.median(xy, axis=0)
    _, vec = np.linalg.eigh(np.cov((xy - c).T))
    u, n = vec[:, 1], vec[:, 0]
    a, b = np.percentile((xy - c) @ u, [5.0, 95.0]), np.percentile((xy - c) @ n, [5.0, 95.0])
    mid = c + 0.5 * (a[0] + a[1]) * u + 0.5 * (b[0] + b[1]) * n
    return mid, u, 0.5 * float(a[1] - a[0]), float(b[1] - b[0])


def on_panel(q: np.ndarray, lines: list, noise: float, cfg: PerceptionConfig) -> bool:
    """Whether the points ``q`` lie on the plane of a panel found elsewhere in the shelf (``lines``: ``_slab``
    of each panel, with its height range (z_lo, z_hi)): at least ``cfg.panel_member_share`` of them within
    half the panel's thickness plus ``cfg.panel_noise_sigmas`` depth-noise sigmas (``noise``, m) of its mid
    plane, along the panel's seen length continued by ``cfg.panel_reach`` (what stands in front of a panel
    hides it, so a shelf's back is seen in pieces between the things on the board). A piece of the same back
    or side panel, cut off by what stands in front of it, is furniture however small."""
    if len(q) < 3:
        return False
    for mid, u, half, thick, z_lo, z_hi in lines:
        d = q[:, :2] - mid
        along = np.abs(d @ u) < half + cfg.panel_reach
        across = np.abs(d @ np.array([-u[1], u[0]])) < 0.5 * thick + cfg.panel_noise_sigmas * noise
        if z_hi < q[:, 2].min() - cfg.panel_reach or z_lo > q[:, 2].max() + cfg.panel_reach:
            continue  # the panel's height range must reach the points' (the same shelf)
        if np.mean(along & across) >= cfg.panel_member_share:
            return True
    return False


def _edge_blocked(poly: np.ndarray, panel_xy: list, cfg: PerceptionConfig) -> np.ndarray:
    """Edge i of ``poly`` (at least ``cfg.blocked_min_edge`` long) is blocked when panel points lie along more
    than ``cfg.blocked_cover`` of it (within ``cfg.blocked_dist``, in ``cfg.blocked_bin`` bins)."""
    out = np.zeros(len(poly), bool)
    if not panel_xy:
        return out
    xy = np.concatenate(panel_xy)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        L = float(np.linalg.norm(e))
        if cfg.blocked_min_edge > L:
            continue
        t = (xy - a) @ e / L
        d = np.abs((xy - a) @ np.array([-e[1], e[0]]) / L)
        m = (d < cfg.blocked_dist) & (t >= 0) & (t <= L)
        if m.any():
            cov = len(np.unique(np.floor(t[m] / cfg.blocked_bin))) * cfg.blocked_bin / L
            out[i] = cov > cfg.blocked_cover
    return out


def _split_rim(p: np.ndarray, comps: list, hull: np.ndarray, cfg: PerceptionConfig) -> list:
    """A component longer than any object (``cfg.max_object_extent``) that runs along the support's outline
    (the foot of a back panel, a board's noisy edge) with something attached to it (a book lying against the
    back) is split: the clusters (``cfg.cluster_radius``) of its points farther than ``cfg.rim_width`` from
    the outline that are large enough to be something in their own right (>= ``cfg.piece_factor`` x
    ``cfg.min_object_points``: what is left of a panel's noise is not) become components of their own, judged
    like any other; the rest stays one piece."""
    out = []
    for c in comps:
        q = p[c]
        if np.ptp(q[:, :2], axis=0).max() <= cfg.max_object_extent:
            out.append(c)
            continue
        rim = boundary_distance(hull, q) < cfg.rim_width
        if rim.mean() < cfg.rim_min_share or (~rim).sum() < cfg.min_object_points:
            out.append(c)
            continue
        rest = c[~rim]
        lab = _clusters(p[rest], cfg.cluster_radius)
        pieces = [rest[lab == j] for j in np.unique(lab)]
        big = [x for x in pieces if len(x) >= cfg.piece_factor * cfg.min_object_points]
        small = [x for x in pieces if len(x) < cfg.piece_factor * cfg.min_object_points]
        out.append(np.concatenate([c[rim]] + small))
        out += big
    return out


def _lift_onto_boards(p: np.ndarray, comps: list, z0: float, boards: list,
                      cfg: PerceptionConfig) -> tuple[list, list, list]:
    """A component on a lower support that climbs a board's front and goes on above the board (a cabinet's
    front face with a globe on the cabinet's top, where the globe hides the top so that the board's seen
    outline stops short of it) is two things: what lies above the board rests on the board, and the face
    below, reaching the board's height and carrying what lies on it, is the board's furniture (its front or
    side). ``boards``: (support index, height, hull, band) of the higher supports, lowest first. A component
    is cut at a board when it has points well below the board (``cfg.min_object_points`` or more), at least
    as many above it, a top edge at the board's height (``cfg.min_object_points`` points in its band: the
    face reaching the board), and the lowest of those above it lie where the board is: on its rectangle
    continued in line past its seen ends by up to half the largest object extent (the board goes on under
    what hides it; across the board only ``cfg.lift_touch``), or within ``cfg.lift_touch`` of the footprint of
    what was lifted onto it already (the board goes on under that too). Returns (the components left whole,
    [(points lifted, support index)], [the faces below the cuts])."""
    left, lifted, faces = list(comps), [], []
    touch = cfg.lift_touch
    regions = {}
    for si, _zb, hull, _band in boards:
        cx, cy, sx, sy, yaw = _min_area_rect(hull)
        reach = 0.5 * cfg.max_object_extent  # what hides the board's end hides at most its own extent
        sx, sy = (sx + 2 * reach, sy + 2 * touch) if sx >= sy else (sx + 2 * touch, sy + 2 * reach)
        regions[si] = [(rect_polygon(cx, cy, sx, sy, yaw), 0.0)]
    n_min = cfg.min_object_points

    def above_board(c, si, zb, band):  # the points of c above board si when c is cut there, else None
        zc = p[c, 2]
        up = zc > zb + band
        if zb < z0 + cfg.lift_min_rise or up.sum() < n_min or (zc < zb - band).sum() < n_min:
            return None
        foot = up & (zc < zb + band + cfg.lift_foot_band)
        if not foot.any() or (np.abs(zc - zb) < band).sum() < n_min:
            return None  # nothing above, or no top edge of a face reaching the board
        fxy = p[c[foot], :2]
        return up if any(inside_convex(poly, fxy, margin=m).any() for poly, m in regions[si]) else None

    def first_cut():
        for k, c in enumerate(left):
            for si, zb, _, band in boards:
                up = above_board(c, si, zb, band)
                if up is not None:
                    return k, si, up
        return None

    # a cut widens the board's region, so the components checked before it are checked again
    while (cut := first_cut()) is not None:
        k, si, up = cut
        c = left.pop(k)
        lifted.append((c[up], si))
        regions[si].append((_hull(p[c[up], :2]), -touch))
        faces.append(c[~up])
    return left, lifted, faces


def _resting_shape(q: np.ndarray, base: float, cfg: PerceptionConfig) -> bool:
    """Whether the points ``q`` (lowest at ``base``) look like an object resting on a top the scan does not
    show, not like the upper part of furniture whose lower part is hidden: at least
    ``cfg.hidden_top_min_width`` across both ways (not a leg, a post or a panel's edge), at most
    ``cfg.hidden_top_max_height`` seen, and a top face seen (>= ``cfg.hidden_top_face_share`` of the points
    within ``cfg.hidden_top_face_band`` of the highest), as any object under a sensor above it shows; a few
    points are not evidence enough (the caller asks for ``cfg.piece_factor`` x ``cfg.min_object_points``)."""
    e = _principal_extents(q)
    zmax = float(q[:, 2].max())
    return bool(e[0] >= cfg.hidden_top_min_width and e[1] <= cfg.max_object_extent
                and zmax - base <= cfg.hidden_top_max_height
                and np.mean(q[:, 2] > zmax - cfg.hidden_top_face_band) >= cfg.hidden_top_face_share
                and not _sparse(q, cfg))


def _nothing_below(p: np.ndarray, q: np.ndarray, band: float, base: float, cs: float,
                   share: float = 0.1) -> bool:
    """True when the scan shows nothing under the points ``q`` (whose lowest points are at ``base``): fewer
    than ``share`` of their ``cs`` xy cells hold a point between the floor band and 3 cm under ``base``."""
    return _cells_with_points_between(p, q, band + 0.01, base - 0.03, cs) < share


def structures(p: np.ndarray, band: float, z_max: float, cfg: PerceptionConfig):
    """Connected structures of the points ``p`` [N, 3] (engine frame) between the floor band and ``z_max``
    (m), on the ``cfg.structure_cell`` grid with gaps under ``cfg.structure_gap`` bridged: (each point's
    structure [N] (-1: outside), the occupied cells' centres [C, 3], each cell's structure [C])."""
    m = np.flatnonzero((p[:, 2] > band) & (p[:, 2] < z_max))
    lab = -np.ones(len(p), np.int64)
    if len(m) == 0:
        return lab, np.zeros((0, 3)), np.zeros(0, np.int64)
    cen, inv = voxel_downsample(p[m], cfg.structure_cell)
    cl = _clusters(cen, cfg.structure_gap)
    lab[m] = cl[inv]
    return lab, cen, cl


def _structure_tops(p: np.ndarray, band: float, cfg: PerceptionConfig):
    """``structures`` up to ``cfg.max_headroom``: the top height and the xy extent of each (index -1, no
    structure: -inf and 0), and each point's structure (-1: in the floor band or above
    ``cfg.max_headroom``)."""
    lab, cen, cl = structures(p, band, cfg.max_headroom, cfg)
    k = int(cl.max()) + 1 if len(cl) else 0
    top = np.full(k + 1, -np.inf)  # index -1 (no structure) -> -inf, extent 0
    np.maximum.at(top, cl, cen[:, 2])
    lo = np.full((k + 1, 2), np.inf)
    hi = np.full((k + 1, 2), -np.inf)
    for a in range(2):
        np.minimum.at(lo[:, a], cl, cen[:, a])
        np.maximum.at(hi[:, a], cl, cen[:, a])
    ext = np.where(np.isfinite(lo).all(axis=1), (hi - lo).max(axis=1), 0.0)
    return top, ext, lab


# ----------------------------------------------------------------------------------------------------------
# the SceneSpec's surfaces and furniture
# ----------------------------------------------------------------------------------------------------------

@dataclass
class SceneParts:
    """The SceneSpec's surfaces (the floor, then one per support, then hidden tops and object tops), its
    furniture, the support ids and the supports' report entries (input frame); completion appends to them."""

    surfaces: list
    sup_ids: list
    info_supports: list
    furniture: list


def scene_parts(p: np.ndarray, supports: list, panels: list, to_input: np.ndarray, cfg: PerceptionConfig,
                floor_friction: float) -> SceneParts:
    """The supports' surfaces and report entries, and the furniture that holds them."""
    surfaces, sup_ids, info_supports = support_surfaces(p, supports, panels, to_input, cfg, floor_friction)
    furniture = group_furniture(p, supports, sup_ids, surfaces, info_supports, cfg)
    return SceneParts(surfaces, sup_ids, info_supports, furniture)


def support_surfaces(p: np.ndarray, supports: list, panels: list, to_input: np.ndarray, cfg: PerceptionConfig,
                     floor_friction: float) -> tuple[list, list, list]:
    """(surfaces: the floor then one per support, support ids, the supports' report entries (input frame)).
    A support's polygon is its hull simplified to ``cfg.max_support_vertices``; edges along panels are
    blocked. A support seen from below (``supports.view_side``: the underside of a board, what rests on its
    unseen top seen past its edge) is reported ``"seen": false``."""
    surfaces: list[Surface] = [Surface(FLOOR, FLOOR, 0.0, rect_polygon(0, 0, 2 * FLOOR_HALF_EXTENT,
                                                                       2 * FLOOR_HALF_EXTENT, 0.0),
                                       np.zeros(4, bool), (0.0, 0.0, 0.0), floor_friction, unbounded=True)]
    sup_ids = []
    info_supports = []
    for k, r in enumerate(supports):
        sid = f"support_{k}"
        sup_ids.append(sid)
        poly = _simplify_convex(r.hull, cfg.max_support_vertices)
        cx, cy, _, _, yaw = _min_area_rect(p[r.idx, :2])
        blocked = _edge_blocked(poly, panels[k], cfg)
        surfaces.append(Surface(sid, "", float(r.z), poly, blocked, (cx, cy, yaw), None))
        outl = _outline(p[r.idx, :2], cfg.grid)
        o3 = np.concatenate([outl, np.full((len(outl), 1), r.z)], axis=1)
        info_supports.append({"id": sid, "height_above_floor": round(float(r.z), 4),
                              "area_m2": round(float(r.area), 4),
                              "outline": _to_input_list(o3, to_input), "owner": None,
                              "seen": getattr(r, "seen_from", "above") != "below"})
    return surfaces, sup_ids, info_supports


def group_furniture(p: np.ndarray, supports: list, sup_ids: list, surfaces: list, info_supports: list,
                    cfg: PerceptionConfig) -> list:
    """Furniture: supports that overlap in xy (shelf boards) belong to one piece, a box per board from the
    floor up. Sets each support surface's and report entry's owner (in place); returns [Furniture]."""
    parent = list(range(len(supports)))
    find = partial(_find, parent)

    for i in range(len(supports)):
        for j in range(i + 1, len(supports)):
            a, b = supports[i], supports[j]
            m = -cfg.furniture_overlap
            if inside_convex(a.hull, b.hull, margin=m).any() or inside_convex(b.hull, a.hull, m).any() \
                    or inside_convex(a.hull, p[b.idx[:: max(1, len(b.idx) // 200)], :2], 0.0).any():
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(len(supports)):
        groups.setdefault(find(i), []).append(i)
    furniture: list[Furniture] = []
    for gi, (_, members) in enumerate(sorted(groups.items(), key=lambda kv: min(kv[1]))):
        name = f"furniture_{gi}"
        solids = []
        allxy = []
        for si in members:
            r = supports[si]
            cx, cy, sx, sy, yaw = _min_area_rect(p[r.idx, :2])
            solids.append(Solid(name, "box", (cx, cy, r.z / 2), (sx, sy, r.z), yaw))
            allxy.append(p[r.idx, :2])
            surfaces[1 + si] = _replace_owner(surfaces[1 + si], name)
            info_supports[si]["owner"] = name
        cx, cy, sx, sy, yaw = _min_area_rect(np.concatenate(allxy))
        furniture.append(Furniture(name, "scan", tuple(solids), tuple(sup_ids[si] for si in members),
                                   rect_polygon(cx, cy, sx, sy, yaw), ("-y", "+x", "+y", "-x"),
                                   float(max(supports[si].z for si in members))))
    return furniture

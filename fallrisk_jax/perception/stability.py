"""Stage 4c, grouping by physical stability: segments merged or split by whether they could stand alone.

An object at rest stands on its support: its centre of mass lies over its contact footprint (Zheng et al.
group point segments by the stability of the volumes they make). After clustering (``segment``, ``resting``)
the segments on each support are judged with the engine's own mechanics (``engine.physics``):

- a segment's **stance** (``stance``): its centre of mass as the completion computes it
  (``complete._complete``: columns from the support up, extruded away from the sensors that saw it), its
  **contact footprint** (the hull of its points within ``cfg.stab_contact_height`` of the support, extruded
  as far as the completion extrudes the whole segment: where it touches it), the distance from the centre
  of mass to that footprint's edge along ``cfg.stab_directions`` horizontal directions
  (``physics.exit_distance``, the distance the engine's sliding and tipping barriers use; 0 when the centre
  of mass is outside) and the height its centre of mass rises before it tips over the nearest edge
  (``physics.tip_rise``: times m g it is the engine's tipping barrier);
- **merge** (``merge_unstable``): a segment that cannot stand on its own (fewer than
  ``cfg.stab_contact_points`` points touching the support, or a margin under ``cfg.stab_min_margin``) where
  a sensor saw the support under its centre of mass (``_Judge.base_in_view``: an unseen contact is not a
  missing one; an object standing behind another shows only its top, and without known sensor positions
  nothing is merged) is part of the neighbour it leans on: the touching segment (closer than
  ``cfg.stab_touch`` in 3-D) with which it makes the most stable union, provided the union stands and stays
  object-sized (``cfg.max_object_extent``). A segment resting on another's top (a stack: its base within
  ``cfg.stack_dz`` of the other's top, its centre over it) stands on that top and is left for ``stacks``. Two
  segments that each stand alone are never merged.
- **split** (``split_implausible``): a segment with a neck (a slab across its principal axis at most
  ``cfg.stab_neck_share`` as wide as the narrower of its two sides' widest slabs) whose two parts each stand
  alone, while the union is not a plausible single volume (its footprint fills under ``cfg.stab_union_fill``
  of its smallest rectangle), is two objects (touching objects that clustering joined). A thin segment (under
  ``cfg.thin_height``: a magazine, a sheet) is plausible in any outline and is not split.

- **split at an upward face** (``split_nonconvex``): a convex solid lies under the plane of each of its faces,
  so a flat upward face inside a segment below its top (``_ledge``, not inside the higher part's outline: a
  cavity) means two objects: side by side (the higher part reaches the support; both must stand) or stacked
  (the higher part's completed centre of mass over the lower part's outline); ``complete`` then starts a
  stacked object's columns at the top it rests on.

``cfg.stab_min_margin = 0`` merges only segments that do not touch their support, and with
``cfg.stab_contact_points = 0`` as well nothing is merged; ``cfg.stab_neck_share = 0`` turns the neck split
off, ``cfg.split_depth = 0`` the face split.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import halfplanes, inside_convex
from fallrisk_jax.perception.complete import _complete, _view_direction, hidden_extrusion
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _hull, _min_area_rect, unique_cells
from fallrisk_jax.perception.occlusion import join_occluded

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Stance:
    """How a segment stands on its support."""

    margin: float  # m, smallest distance from the centre of mass to the contact footprint's edge (0: outside)
    barrier: float  # m, rise of the centre of mass before it tips over that edge (physics.tip_rise)
    contact: int  # points within cfg.stab_contact_height of the support
    com: tuple  # (x, y, z) m, the completed centre of mass

    def stands(self, cfg: PerceptionConfig) -> bool:
        return self.contact >= cfg.stab_contact_points and self.margin >= cfg.stab_min_margin


def footprint_margin(poly: np.ndarray, com_xy: np.ndarray, n_directions: int) -> float:
    """Smallest distance (m) from ``com_xy`` to the edge of the convex polygon ``poly`` over ``n_directions``
    horizontal directions: the engine's ``physics.exit_distance`` (0 when the point is outside). The
    half-planes are padded (repeating the first) to a power of two, so that one compile serves many."""
    n, b = halfplanes(np.asarray(poly, float))
    size = 1 << max(3, int(np.ceil(np.log2(len(b)))))
    pad = size - len(b)
    n = np.concatenate([n, np.repeat(n[:1], pad, axis=0)])
    b = np.concatenate([b, np.repeat(b[:1], pad)])
    return float(_margin_jit(n.astype(np.float32), b.astype(np.float32), np.asarray(com_xy, np.float32),
                             n_directions))


@lru_cache(maxsize=1)
def _margin_fn():
    import jax
    import jax.numpy as jnp

    from fallrisk_jax.engine.physics import directions, exit_distance

    def margin(n, b, com, n_directions):
        s, _ = exit_distance(n, b, jnp.zeros(b.shape, bool), com, directions(n_directions))
        return jnp.min(s)

    return jax.jit(margin, static_argnums=3)


def _margin_jit(n, b, com, n_directions):
    return _margin_fn()(n, b, com, n_directions)


def tip_height(margin: float, h: float) -> float:
    """Rise (m) of a centre of mass ``h`` above its support before it tips over an edge ``margin`` away
    (``physics.tip_rise``)."""
    from fallrisk_jax.engine.physics import tip_rise

    return float(tip_rise(np.float64(margin), np.float64(h)))


def stance(q: np.ndarray, z0: float, view: np.ndarray | None, cfg: PerceptionConfig) -> Stance:
    """The ``Stance`` of the points ``q`` [N, 3] (engine frame) on a support at height ``z0``, seen along
    ``view`` (``complete._view_direction``, or None)."""
    _, com, _, _ = _complete(q, z0, view, cfg.column, top_radius=cfg.top_radius)
    low = q[q[:, 2] < z0 + cfg.stab_contact_height]
    if len(low) < max(cfg.stab_contact_points, 3):
        return Stance(0.0, 0.0, len(low), tuple(map(float, com)))
    # the contact as far as the object hides it behind its seen points (the completion's extrusion)
    foot = hidden_extrusion(q[:, :2], view, 0.0, low[:, :2])
    try:
        poly = _hull(foot)
    except InputError:  # a footprint on a line: no area to stand on
        return Stance(0.0, 0.0, len(low), tuple(map(float, com)))
    m = footprint_margin(poly, com[:2], cfg.stab_directions)
    return Stance(m, tip_height(m, float(com[2] - z0)), len(low), tuple(map(float, com)))


def _touching(p: np.ndarray, segs: list, radius: float) -> set:
    """Pairs (i, j), i < j, of segments (point-index arrays) with points closer than ``radius``."""
    if len(segs) < 2:
        return set()
    lab = np.concatenate([np.full(len(c), i) for i, c in enumerate(segs)])
    pairs = cKDTree(p[np.concatenate(segs)]).query_pairs(radius, output_type="ndarray")
    a, b = lab[pairs[:, 0]], lab[pairs[:, 1]]
    sel = a != b
    return {(min(x, y), max(x, y)) for x, y in zip(a[sel].tolist(), b[sel].tolist(), strict=True)}


def _on_top_of(qa: np.ndarray, qb: np.ndarray, cfg: PerceptionConfig) -> bool:
    """Whether the points ``qa`` rest on the top of ``qb`` (a stack): ``qa``'s base within ``cfg.stack_dz``
    of ``qb``'s top and ``qa``'s centroid over ``qb``'s footprint."""
    base_a = float(np.percentile(qa[:, 2], 2))
    top_b = float(np.percentile(qb[:, 2], 95))
    if abs(base_a - top_b) > cfg.stack_dz or base_a < float(np.percentile(qb[:, 2], 50)):
        return False
    try:
        return bool(inside_convex(_hull(qb[:, :2]), qa[:, :2].mean(axis=0)[None], margin=0.0)[0])
    except InputError:  # an outline on a line
        return False


class _Judge:
    """Stances of point sets on one support, cached by their points; and whether a sensor saw where a point
    set should touch the support (``base_in_view``)."""

    def __init__(self, p: np.ndarray, z0: float, eyes, tree, cfg: PerceptionConfig,
                 shared: dict | None = None):
        self.p, self.z0, self.eyes, self.tree, self.cfg = p, z0, eyes, tree, cfg
        self.cache: dict = {}
        self.shared = {} if shared is None else shared  # a tree of all points, built once for all supports

    def base_in_view(self, c: np.ndarray, com: tuple) -> bool:
        """Whether some sensor's sight line to the support under the centre of mass ``com`` of the points
        ``c`` (at ``cfg.stab_contact_height / 2`` over it) passes no scan point above the support's band other
        than ``c``'s own (stopping ``cfg.stab_touch`` short): a missing contact there was in view. Unknown
        sensors (or no sight line): False."""
        cfg = self.cfg
        if self.eyes is None or len(self.eyes) == 0:
            return False
        if self.tree is None:
            if "tree" not in self.shared:
                self.shared["tree"] = cKDTree(self.p)
            self.tree = self.shared["tree"]
        tree = self.tree
        own = np.zeros(len(self.p), bool)
        own[c] = True
        target = np.array([com[0], com[1], self.z0 + 0.5 * cfg.stab_contact_height])
        for e in self.eyes:
            v = target - e
            L = float(np.linalg.norm(v))
            t = np.arange(cfg.view_start, L - cfg.stab_touch, cfg.view_step)
            if len(t) == 0:
                continue
            line = e + t[:, None] * (v / L)
            hits = {i for lst in tree.query_ball_point(line, cfg.view_block_radius) for i in lst}
            hits = [i for i in hits if not own[i] and self.p[i, 2] > self.z0 + cfg.plane_tol]
            if not hits:
                return True
        return False

    def view(self, c: np.ndarray) -> np.ndarray | None:
        """The sensors' view direction of the points ``c`` (``complete._view_direction``)."""
        if self.tree is None and self.eyes is not None and len(self.eyes) > 1:
            if "tree" not in self.shared:
                self.shared["tree"] = cKDTree(self.p)
            self.tree = self.shared["tree"]
        return _view_direction(self.p[c], self.eyes, self.tree, self.cfg)

    def __call__(self, c: np.ndarray) -> Stance:
        key = (len(c), int(c.min()), int(c.max()), int(c.sum()))
        if key not in self.cache:
            q = self.p[c]
            view = _view_direction(q, self.eyes, self.tree, self.cfg)
            self.cache[key] = stance(q, self.z0, view, self.cfg)
        return self.cache[key]


def merge_unstable(p: np.ndarray, segs: list, judge: _Judge, cfg: PerceptionConfig) -> list:
    """The segments (point-index arrays on one support) with every one that cannot stand alone merged into
    the touching neighbour it makes the most stable object-sized union with (see the module docstring)."""
    segs = list(segs)
    if cfg.stab_min_margin <= 0 and cfg.stab_contact_points <= 0:
        return segs
    changed = True
    while changed and len(segs) > 1:
        changed = False
        touch = _touching(p, segs, cfg.stab_touch)
        leaning = {i for pair in touch for i in pair}  # only a segment with a neighbour can merge
        for a in sorted(leaning, key=lambda i: len(segs[i])):
            sa = judge(segs[a])
            # standing, or its contact hidden from the sensors (an object behind another shows its top only)
            if sa.stands(cfg) or not judge.base_in_view(segs[a], sa.com):
                continue
            best, best_b = None, -1.0
            for i, j in touch:
                if a not in (i, j):
                    continue
                b = j if i == a else i
                if _on_top_of(p[segs[a]], p[segs[b]], cfg):  # a stack: it stands on b's top
                    continue
                u = np.concatenate([segs[a], segs[b]])
                if np.ptp(p[u, :2], axis=0).max() > cfg.max_object_extent:
                    continue
                su = judge(u)
                if su.stands(cfg) and su.barrier > best_b:
                    best, best_b = b, su.barrier
            if best is not None:
                log.debug("stability: merged a segment of %d points (margin %.3f, contact %d) into one of %d",
                          len(segs[a]), sa.margin, sa.contact, len(segs[best]))
                segs[best] = np.concatenate([segs[a], segs[best]])
                del segs[a]
                changed = True
                break
    return segs


def _neck_split(q: np.ndarray, cfg: PerceptionConfig) -> np.ndarray | None:
    """[N] bool (one side) of the deepest neck of the points ``q`` across their principal xy axis, or None:
    the occupied ``cfg.obj_cell`` cells per slab, at most ``cfg.stab_neck_share`` of the narrower side's
    widest slab."""
    xy = q[:, :2] - q[:, :2].mean(axis=0)
    if len(q) < 3:
        return None
    _, vec = np.linalg.eigh(np.cov(xy.T))
    t, w = xy @ vec[:, 1], xy @ vec[:, 0]  # along the principal axis, across it
    cs = cfg.obj_cell
    ti = np.floor((t - t.min()) / cs).astype(np.int64)
    wi = np.floor((w - w.min()) / cs).astype(np.int64)
    n = int(ti.max()) + 1
    if n < 5:
        return None
    width = np.zeros(n)
    for k, cnt in zip(*np.unique(ti * (int(wi.max()) + 1) + wi, return_counts=True), strict=True):
        if cnt >= 1:
            width[k // (int(wi.max()) + 1)] += 1
    best, best_r = None, cfg.stab_neck_share
    for k in range(2, n - 2):
        side = min(width[:k].max(), width[k + 1:].max())
        r = width[k] / max(side, 1.0)
        if r <= best_r:
            best, best_r = k, r
    return None if best is None else ti < best


def split_implausible(p: np.ndarray, segs: list, judge: _Judge, cfg: PerceptionConfig) -> list:
    """The segments with each implausible union of two standing parts split at its neck (module docstring)."""
    if cfg.stab_neck_share <= 0:
        return list(segs)
    out = []
    for c in segs:
        q = p[c]
        # a thin thing (a magazine, a sheet: under cfg.thin_height) is plausible in any outline
        big = len(c) >= 2 * cfg.piece_factor * cfg.min_object_points and \
            float(np.percentile(q[:, 2], 98)) - judge.z0 >= cfg.thin_height
        side = _neck_split(q, cfg) if big else None
        if side is None or min(side.sum(), (~side).sum()) < cfg.piece_factor * cfg.min_object_points:
            out.append(c)
            continue
        _, _, sx, sy, _ = _min_area_rect(q[:, :2])
        cells = len(unique_cells(np.floor(q[:, :2] / cfg.obj_cell).astype(np.int64))) * cfg.obj_cell ** 2
        fill = cells / max(sx * sy, 1e-9)
        a, b = c[side], c[~side]
        if fill < cfg.stab_union_fill and judge(a).stands(cfg) and judge(b).stands(cfg):
            log.debug("stability: split a segment of %d points (fill %.2f) into %d + %d", len(c), fill,
                      len(a), len(b))
            out += [a, b]
        else:
            out.append(c)
    return out


def _cell_tops(q: np.ndarray, cfg: PerceptionConfig) -> tuple:
    """(cell index per point [N], highest point per cell [C], points per cell [C]) on the ``cfg.obj_cell``
    xy grid."""
    cells, inv, cnt = unique_cells(np.floor(q[:, :2] / cfg.obj_cell).astype(np.int64), return_inverse=True,
                                   return_counts=True)
    inv = inv.ravel()
    top = np.full(len(cells), -np.inf)
    np.maximum.at(top, inv, q[:, 2])
    return inv, top, cnt


def _ledge(q: np.ndarray, cfg: PerceptionConfig) -> tuple | None:
    """(level z, [C] bool low cells, cell index per point, cell tops) of an upward face inside the points
    ``q`` below their top: the tops of the ``cfg.obj_cell`` cells holding at least ``cfg.raise_tall_points``
    points (depth noise scatters single points) split in two by the best 1-D two-means threshold, at least
    ``cfg.split_min_cells`` cells each, the two levels more than ``cfg.split_dz`` apart and the lower one flat
    (robust spread of its tops at most ``cfg.split_face_spread``) and a face: at least ``cfg.split_min_cells``
    of its cells hold half their points within ``cfg.split_face_spread`` of their top (a side's top edge, cut
    off where something hides it, holds the side's points below). None without one."""
    inv, top, cnt = _cell_tops(q, cfg)
    ok = np.flatnonzero(cnt >= cfg.raise_tall_points)
    n, k = len(ok), cfg.split_min_cells
    if n < 2 * k:
        return None
    order = ok[np.argsort(top[ok])]
    s = top[order]
    cs, cs2 = np.cumsum(s), np.cumsum(s * s)
    t = np.arange(k, n - k + 1)  # within-class sums of squares of s[:t] and s[t:]
    ss = (cs2[t - 1] - cs[t - 1] ** 2 / t) + (cs2[-1] - cs2[t - 1]) - (cs[-1] - cs[t - 1]) ** 2 / (n - t)
    b = int(t[np.argmin(ss)])
    lo = float(np.median(s[:b]))
    if float(np.median(s[b:])) - lo <= cfg.split_dz or \
            1.4826 * float(np.median(np.abs(s[:b] - lo))) > cfg.split_face_spread:
        return None
    low = np.zeros(len(top), bool)
    low[order[:b]] = True
    # a face, not the top edge of a side that something hides higher up: the cell's points lie at its top
    near = np.bincount(inv, weights=np.abs(q[:, 2] - top[inv]) <= cfg.split_face_spread, minlength=len(top))
    if int((low & (near >= 0.5 * cnt)).sum()) < k:
        return None
    return lo, low, inv, top


def split_nonconvex(p: np.ndarray, segs: list, judge: _Judge, cfg: PerceptionConfig, depth: int = 0) -> list:
    """The segments with an upward face below their top split there into two objects (see below).

    A convex solid lies wholly under the plane of each of its faces, so an upward face (``_ledge``: a flat
    level of the segment's cell tops, lower than the rest by more than ``cfg.split_dz``) with part of the
    segment higher up means two objects that clustering joined, or one non-convex one. A face under the
    higher part (the cells whose tops are over the face's level + ``cfg.split_dz`` / 2), with at least
    ``cfg.split_cavity_share`` of its points inside that part's outline, is a cavity (a mug's inside bottom)
    and is left alone. Otherwise, when the higher part
    - reaches down to the support (its lowest points within ``cfg.stab_contact_height`` of it), it is two
      objects side by side, each standing alone on the support (``Stance.stands``); points go with their cell;
    - does not, it is a stack: the higher part's points more than 2 ``cfg.split_face_spread`` above the face
      rest on the lower one's top face, and are an object of their own when their centre of mass (completed
      from the face up) lies ``cfg.stab_min_margin`` inside the outline of the rest (which rests as the whole
      did).
    Each part holds at least ``cfg.piece_factor * cfg.min_object_points`` points; the parts are split again
    (three boxes stacked), ``cfg.split_depth`` times at most; ``cfg.split_depth = 0`` turns it off."""
    if cfg.split_depth <= depth:
        return list(segs)
    out = []
    minp = cfg.piece_factor * cfg.min_object_points
    for c in segs:
        q = p[c]
        led = _ledge(q, cfg) if len(c) >= 2 * minp else None
        parts = None
        if led is not None:
            lo, low, inv, top = led
            hi = (top > lo + 0.5 * cfg.split_dz)[inv]
            face = low[inv] & (np.abs(q[:, 2] - lo) <= cfg.split_face_spread)
            if min(hi.sum(), (~hi).sum()) < minp or _cavity(q[hi, :2], q[face, :2], cfg):
                pass
            elif float(np.percentile(q[hi, 2], 2)) < judge.z0 + cfg.stab_contact_height:  # side by side
                if judge(c[hi]).stands(cfg) and judge(c[~hi]).stands(cfg):
                    parts = [c[~hi], c[hi]]
            else:  # stacked: the higher part rests on the face
                up = hi & (q[:, 2] > lo + 2.0 * cfg.split_face_spread)
                if min(up.sum(), (~up).sum()) >= minp and \
                        _rests_on(q[up], q[~up], lo, judge.view(c[up]), cfg):
                    parts = [c[~up], c[up]]
        if parts is None:
            out.append(c)
            continue
        log.debug("stability: split a segment of %d points at an upward face %.3f m up into %d + %d", len(c),
                  led[0] - judge.z0, len(parts[0]), len(parts[1]))
        out += split_nonconvex(p, parts, judge, cfg, depth + 1)
    return out


def _cavity(high_xy: np.ndarray, face_xy: np.ndarray, cfg: PerceptionConfig) -> bool:
    """Whether ``cfg.split_cavity_share`` of the face's points ``face_xy`` lie inside the outline of the
    higher part's ``high_xy`` (or there is no face or outline)."""
    try:
        return len(face_xy) == 0 or \
            inside_convex(_hull(high_xy), face_xy, margin=0.0).mean() >= cfg.split_cavity_share
    except InputError:  # the higher part on a line: no outline
        return True


def _rests_on(upper: np.ndarray, rest: np.ndarray, z_face: float, view: np.ndarray | None,
              cfg: PerceptionConfig) -> bool:
    """Whether the points ``upper``, completed from the face at ``z_face`` up, have their centre of mass
    ``cfg.stab_min_margin`` inside the outline of the points ``rest`` (``footprint_margin``)."""
    try:
        poly = _hull(rest[:, :2])
    except InputError:  # an outline on a line
        return False
    com = _complete(upper, z_face, view, cfg.column, top_radius=cfg.top_radius)[1]
    return footprint_margin(poly, com[:2], cfg.stab_directions) >= cfg.stab_min_margin


def regroup(p: np.ndarray, objects_pts: list, supports: list, eyes: np.ndarray | None,
            cfg: PerceptionConfig) -> list:
    """Objects [(point indices, support index)] after the stability merge and split, support by support
    (the floor is index -1 at height 0; objects on a support the scan does not show, < -1, are kept)."""
    if cfg.stab_min_margin <= 0 and cfg.stab_contact_points <= 0 and cfg.stab_neck_share <= 0 and \
            cfg.split_depth <= 0 and cfg.occl_max_gap <= 0:
        return list(objects_pts)
    tree = cKDTree(p) if eyes is not None and len(eyes) > 1 else None
    first = np.full(len(p), len(objects_pts), np.int64)  # the input's order, kept where nothing changed
    for k, (c, _) in enumerate(objects_pts):
        first[c] = np.minimum(first[c], k)
    out = [(c, si) for c, si in objects_pts if si < -1]
    shared: dict = {}
    for si in sorted({si for _, si in objects_pts if si >= -1}):
        z0 = 0.0 if si < 0 else float(supports[si].z)
        judge = _Judge(p, z0, eyes, tree, cfg, shared)
        segs = [c for c, s in objects_pts if s == si]
        segs = split_implausible(p, merge_unstable(p, segs, judge, cfg), judge, cfg)
        segs = split_nonconvex(p, segs, judge, cfg)
        segs = join_occluded(p, segs, z0, eyes, cfg)
        out += [(c, si) for c in segs]
    return sorted(out, key=lambda o: (int(first[o[0]].min()), int(o[0].min())))

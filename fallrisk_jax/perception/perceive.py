"""From a scan (``PointCloud``) to a ``SceneSpec``: gravity, floor, support surfaces, objects, completed volumes.

Host only (numpy/scipy/Open3D). Stages of :func:`perceive`:

1. clean + units: drop NaN/inf, rescale millimetres (``io.to_metres``), voxel-downsample early (``cfg.voxel``),
   keeping the voxel index of every input point so that labels go back to the full cloud;
2. gravity: normals (Open3D), the densest normal direction (within 50 deg of the frame's prior "up" when the
   frame is known: camera clouds y down, ``z up`` PLY); refined by a least-squares fit to the floor;
3. horizontal surfaces: peaks of the height histogram of upward-facing points, split into xy-connected regions
   (2 cm grid); the floor is the lowest large region (a warning when no floor is visible), supports are the
   other large regions;
4. objects: Euclidean clustering (radius graph + connected components) of what is neither floor nor support;
   a cluster resting on a support is an object (a stack when it rests on another object's top), clusters
   reaching below the support are furniture, from which the parts standing on a support are cut out again;
5. completion: each object's xy footprint (convex hull of its points, extruded away from a single sensor) is
   filled in columns from the surface it rests on up to the observed top; volume and centre of mass are sums
   over those columns. A cluster whose points fit a sphere resting on its support (``_ball``) is that sphere.

The engine frame: metres, z up, floor at z = 0; ``SceneSpec.to_input_frame`` maps it back to the input frame.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.io import PointCloud, to_metres
from fallrisk_jax.scene.spec import FLOOR, FLOOR_HALF_EXTENT, Furniture, ObjectSpec, SceneSpec, Solid, Surface, rect_polygon

log = logging.getLogger(__name__)

FURNITURE_LABEL = -1
FLOOR_LABEL = -2
UNSEEN_SUPPORT = -2  # support index of an object held by something the scan does not show (-1: the floor)
INVALID_LABEL = -3


@dataclass(frozen=True)
class PerceptionConfig:
    voxel: float = 0.01  # m, processing resolution (downsample first)
    normal_voxel: float = 0.03  # m, normals (and gravity) are computed on this coarser grid
    normal_radius: float = 0.1  # m
    normal_nn: int = 30
    noise_k: float = 0.0015  # depth noise sigma = noise_k * range^2 (m) when the sensor position is known
    up_cone_deg: float = 50.0  # how far gravity may be from the frame's prior up (camera pitch 30-40 deg)
    horizontal_deg: float = 15.0  # a point's normal within this of up: an upward-facing point
    plane_tol: float = 0.012  # m, half-thickness of a support's inlier band
    grid: float = 0.03  # m, xy grid of horizontal regions
    min_support_area: float = 0.08  # m^2 (small side tables, chair seats, shelf boards)
    min_support_extent: float = 0.3  # m, longest side of a support's box
    min_support_height: float = 0.05  # m above the floor (a shelf's bottom board)
    obj_cell: float = 0.02  # m, height-map cell of the object search on a support
    min_object_height: float = 0.008  # m, a raised cell is at least this far above its support
    split_dz: float = 0.03  # m, neighbouring raised cells whose tops differ more belong to different objects
    support_margin: float = 0.04  # m, objects may overhang a support's outline by this much
    grow_rings: int = 2  # cells a thin object's footprint may grow past its raised cells (_grow_thin)
    min_height_seen_from_below: float = 0.035  # m, on a board every sensor saw from below (its top unseen)
    max_object_range: float = 6.0  # m from the nearest sensor; farther clusters are not assessed (depth noise)
    fragment_gap: float = 0.025  # m, height-map components closer than this in 3-D may be one object ...
    max_fragment_union: float = 0.3  # m, ... when the union is no wider than this
    support_search: float = 0.12  # m, objects hiding a support's edge may reach this far past its seen outline
    max_headroom: float = 2.5  # m
    min_floor_area: float = 0.3  # m^2
    floor_visible_area: float = 1.5  # m^2: a smaller lowest surface triggers the "no floor visible" warning
    cluster_radius: float = 0.022  # m, Euclidean clustering
    min_object_points: int = 15  # downsampled points
    min_object_extent: float = 0.04  # m, a smaller footprint is noise or a leg
    min_side_coverage: float = 0.15  # share of its side-view bounding box an object's points cover (_sparse)
    object_clearance: float = 0.004  # m above the support band
    max_object_extent: float = 0.65  # m, a larger cluster is furniture
    max_floor_object_height: float = 0.65  # m
    min_unseen_support_height: float = 0.3  # m: a cluster this high with nothing seen below it rests on a hidden top
    column: float = 0.005  # m, completion column size
    # balls (_ball): a cluster whose points fit a sphere resting on its support is completed as that sphere. On
    # the real scans the TUM globe is the one ball (fit RMS 0.059 r, seen height 1.01 x 2r, seen width 0.86 x 2r,
    # coverage 0.69); the clusters with ball-like extents (cups, boxes, vases, bottles) fit with RMS >= 0.145 r,
    # and the tall thin ones that fit better (bottles, posts: RMS 0.025-0.072 r) are at most 0.48 x 2r wide
    ball_rms: float = 0.08  # the fit's RMS residual is at most this share of r ...
    ball_rms_noise: float = 2.5  # ... and at most this many depth-noise sigmas at the cluster's range ...
    ball_rms_floor: float = 0.005  # m, ... plus this (half a voxel: centroids and surface texture)
    ball_height: tuple = (0.85, 1.15)  # the seen top's height above the support, as a share of 2r
    ball_width: tuple = (0.7, 1.15)  # the seen extent across the view, as a share of 2r (a neighbour may hide
    #                                  a side: the globe's is 0.86; more than 1 is something wider than a ball)
    ball_coverage: float = 0.85  # the unit directions from the centre to the points average to at most this
    #                              length: not a flat patch (a cap of 46 deg half-angle; a hemisphere seen from
    #                              its pole, foreshortened, is 0.67)
    ball_cd: float = 0.47  # drag coefficient of a sphere
    max_support_vertices: int = 16
    density: float = 700.0
    friction: float = 0.6
    cd: float = 1.05
    up_hint: tuple | None = None  # force the up direction (input frame), e.g. (0, 0, 1)


@dataclass
class Segmentation:
    """Per-point labels of the input cloud: object index (into ``SceneSpec.objects``) >= 0, -1 furniture/other,
    -2 floor, -3 invalid (NaN). ``names[i]`` is object i's name; ``engine_points`` the cloud in the engine frame."""

    labels: np.ndarray  # [N] int32
    names: list
    engine_points: np.ndarray | None = None  # [N, 3] float32 (NaN where invalid)
    timings: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


# ----------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------

def _find(parent, x):
    """Union-find root of ``x`` in the forest ``parent`` (list or int array, edited in place: path halving)."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def voxel_downsample(pts: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids ``[M, 3]`` of occupied voxels and the voxel index ``[N]`` of every point."""
    q = np.floor((pts - pts.min(axis=0)) / voxel).astype(np.int64)
    dims = q.max(axis=0) + 1
    key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cen = np.stack([np.bincount(inv, pts[:, k], len(cnt)) for k in range(3)], axis=1) / cnt[:, None]
    return cen, inv


def _normals(pts: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius, max_nn=cfg.normal_nn))
    return np.asarray(pc.normals)


def _rotation_to_z(up: np.ndarray) -> np.ndarray:
    """Rotation ``R`` with ``R @ up = z`` (the smallest one)."""
    up = up / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


PRIORS = {"camera": (0.0, -1.0, 0.0), "z_up": (0.0, 0.0, 1.0), "y_up": (0.0, 1.0, 0.0)}


def _estimate_up(pts: np.ndarray, nrm: np.ndarray, cloud: PointCloud, cfg: PerceptionConfig) -> np.ndarray:
    if cfg.up_hint is not None:
        u = np.asarray(cfg.up_hint, float)
        return u / np.linalg.norm(u)
    prior = PRIORS.get(cloud.frame_hint)
    rng = np.random.default_rng(0)
    n = nrm
    if prior is not None:
        prior = np.asarray(prior)
        d = n @ prior
        n = n * np.sign(d)[:, None]
        n = n[np.abs(d) > math.cos(math.radians(cfg.up_cone_deg))]
    if len(n) < 50:
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or shelf "
                         f"facing up); scan a scene that shows the floor or a support surface")
    sub = n[rng.choice(len(n), min(len(n), 20000), replace=False)]
    seeds = sub[rng.choice(len(sub), min(len(sub), 1500), replace=False)]
    cos8 = math.cos(math.radians(8.0))
    score = (np.abs(seeds @ sub.T) > cos8).sum(axis=1)
    best = seeds[int(np.argmax(score))]
    for deg in (8.0, 4.0):
        d = sub @ best
        m = np.abs(d) > math.cos(math.radians(deg))
        best = (sub[m] * np.sign(d[m])[:, None]).mean(axis=0)
        best /= np.linalg.norm(best)
    if score.max() < max(30, 0.02 * len(sub)):
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or shelf "
                         f"facing up); scan a scene that shows the floor or a support surface")
    if prior is not None:
        return best if best @ prior > 0 else -best
    # no prior: the floor (the most populated upward-facing height) lies low in the scan
    h = pts @ best
    hz = h[np.abs(nrm @ best) > cos8]
    hist, edges = np.histogram(hz, bins=max(10, int((hz.max() - hz.min()) / 0.01) + 1))
    peak = edges[int(np.argmax(hist))]
    lo, hi = np.percentile(h, [1, 99])
    return best if (peak - lo) < (hi - peak) else -best


def _hull(xy: np.ndarray) -> np.ndarray:
    """Convex hull [P, 2] CCW of [N, 2] points (scipy/Qhull); ``InputError`` when degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    xy = np.asarray(xy, float)
    if len(xy) < 3:
        raise InputError("a polygon needs at least 3 distinct points")
    try:
        h = ConvexHull(xy)
    except (QhullError, ValueError):
        raise InputError("degenerate outline (all points on a line)") from None
    return xy[h.vertices]  # 2-D hulls come counter-clockwise


def _simplify_convex(poly: np.ndarray, kmax: int) -> np.ndarray:
    """Drop the vertices that lose the least area until at most ``kmax`` remain (stays convex, CCW)."""
    poly = np.asarray(poly, float)
    while len(poly) > kmax:
        prev, nxt = np.roll(poly, 1, axis=0), np.roll(poly, -1, axis=0)
        tri = 0.5 * np.abs((poly[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1])
                           - (nxt[:, 0] - prev[:, 0]) * (poly[:, 1] - prev[:, 1]))
        poly = np.delete(poly, int(np.argmin(tri)), axis=0)
    return poly


def _min_area_rect(pts2: np.ndarray) -> tuple[float, float, float, float, float]:
    """(cx, cy, sx, sy, yaw) of the smallest-area rectangle around ``pts2`` [N, 2]."""
    try:
        hull = _hull(pts2)
    except InputError:
        c = pts2.mean(axis=0)
        ext = np.ptp(pts2, axis=0) + 1e-3
        return float(c[0]), float(c[1]), float(ext[0]), float(ext[1]), 0.0
    best = None
    for i in range(len(hull)):
        e = hull[(i + 1) % len(hull)] - hull[i]
        yaw = math.atan2(e[1], e[0])
        c, s = math.cos(yaw), math.sin(yaw)
        loc = hull @ np.array([[c, -s], [s, c]])
        lo, hi = loc.min(axis=0), loc.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            mid = 0.5 * (lo + hi)
            cen = np.array([[c, -s], [s, c]]) @ mid
            best = (area, float(cen[0]), float(cen[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]), yaw)
    _, cx, cy, sx, sy, yaw = best
    yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2  # a rectangle's yaw is defined modulo pi
    return cx, cy, max(sx, 1e-3), max(sy, 1e-3), yaw


def _inside_convex(poly: np.ndarray, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """[M] bool: points inside the CCW convex polygon shrunk by ``margin`` (negative margin grows it)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    ln = np.linalg.norm(e, axis=1) + 1e-12
    cross = (e[None, :, 0] * (xy[:, None, 1] - a[None, :, 1]) - e[None, :, 1] * (xy[:, None, 0] - a[None, :, 0]))
    return (cross / ln[None, :] >= margin).all(axis=1)


def _clusters(pts: np.ndarray, radius: float) -> np.ndarray:
    """Euclidean clustering: connected components of the ``radius`` graph. Labels [N]."""
    if len(pts) == 0:
        return np.zeros(0, int)
    tree = cKDTree(pts)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    return connected_components(g, directed=False)[1]


def _outline(xy: np.ndarray, grid: float) -> np.ndarray:
    """Non-convex outline [P, 2] of a set of xy points (boundary of its rasterised mask, simplified)."""
    import contourpy

    q = np.floor(xy / grid).astype(np.int64)
    q0 = q.min(axis=0) - 1
    q -= q0
    img = np.zeros(tuple(q.max(axis=0) + 2), float)
    img[q[:, 0], q[:, 1]] = 1.0
    lines = contourpy.contour_generator(z=img.T).lines(0.5)
    if not lines:
        return _hull(xy)
    ln = max(lines, key=len)
    pts = (ln + q0 + 0.5) * grid  # contour coords are (col=x index, row=y index)
    return _douglas_peucker(pts[:-1] if np.allclose(pts[0], pts[-1]) else pts, grid)


def _douglas_peucker(p: np.ndarray, tol: float) -> np.ndarray:
    if len(p) < 4:
        return p
    keep = np.zeros(len(p), bool)
    keep[0] = keep[-1] = True
    stack = [(0, len(p) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = p[i], p[j]
        ab = b - a
        n = np.linalg.norm(ab) + 1e-12
        d = np.abs(ab[0] * (p[i + 1:j, 1] - a[1]) - ab[1] * (p[i + 1:j, 0] - a[0])) / n
        k = int(np.argmax(d))
        if d[k] > tol:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return p[keep]


# ----------------------------------------------------------------------------------------------------------
# stages
# ----------------------------------------------------------------------------------------------------------
@dataclass
class _Region:
    z: float
    idx: np.ndarray  # indices into the downsampled cloud
    area: float
    hull: np.ndarray  # convex CCW xy
    extent: float
    sigma: float = 0.003  # measured spread (1.4826 MAD) of its inlier heights
    ref: np.ndarray | None = None  # the inliers of its own height band (before merging), for the noise map


def _horizontal_regions(p: np.ndarray, up_mask: np.ndarray, tol: np.ndarray, cfg: PerceptionConfig) -> list[_Region]:
    """Large flat upward-facing regions (engine frame ``p``).

    Peaks of the height histogram of upward-facing points; each peak's band half-width follows the measured
    spread of its inlier heights (robust MAD), not a range noise model; a band is split into xy-connected
    regions (``cfg.grid`` raster, closed by one cell) and regions of at least ``cfg.min_support_area`` kept.
    ``tol`` is unused (kept for the call signature).
    """
    from scipy import ndimage

    z = p[:, 2]
    cand = np.flatnonzero(up_mask)
    if len(cand) == 0:
        return []
    zc = z[cand]
    bw = 0.005
    bins = np.arange(zc.min() - 0.01, zc.max() + 0.015, bw)
    min_pts = 40
    out: list[_Region] = []
    cell_area = cfg.grid ** 2
    for _ in range(60):
        if len(cand) < min_pts:
            break
        hist, edges = np.histogram(zc, bins=bins)
        hist = ndimage.gaussian_filter1d(hist.astype(float), 1.0)
        if hist.max() < 4:
            break
        k = int(np.argmax(hist))
        z0 = 0.5 * (edges[k] + edges[k + 1])
        w = 0.02
        for _it in range(4):
            band = np.abs(zc - z0) < w
            if not band.any():
                break
            z0 = float(np.median(zc[band]))
            s = 1.4826 * float(np.median(np.abs(zc[band] - z0)))
            w = float(np.clip(3.0 * s, 0.008, 0.035))
        band = np.abs(zc - z0) < w
        band |= np.abs(zc - 0.5 * (edges[k] + edges[k + 1])) < 0.6 * bw
        sel = cand[band]
        cand, zc = cand[~band], zc[~band]
        if len(sel) < 10:
            continue
        q = np.floor(p[sel, :2] / cfg.grid).astype(np.int64)
        q0 = q.min(axis=0)
        q -= q0
        img = np.zeros(tuple(q.max(axis=0) + 1), bool)
        img[q[:, 0], q[:, 1]] = True
        closed = ndimage.binary_closing(np.pad(img, 2), structure=np.ones((3, 3)))[2:-2, 2:-2] | img
        lab_img, nlab = ndimage.label(closed, structure=np.ones((3, 3)))
        lab = lab_img[q[:, 0], q[:, 1]] - 1
        for r in range(nlab):
            m = lab == r
            if m.sum() < min_pts:
                continue
            ri = sel[m]
            area = float((lab_img == r + 1).sum()) * cell_area
            if area < cfg.min_support_area:
                continue
            try:
                hull = _hull(p[ri, :2])
            except InputError:
                continue
            _, _, sx, sy, _ = _min_area_rect(p[ri, :2])
            zr = float(np.median(z[ri]))
            sr = 1.4826 * float(np.median(np.abs(z[ri] - zr)))
            reg = _Region(zr, ri, area, hull, max(sx, sy))
            reg.sigma = max(sr, 0.002)
            reg.ref = ri
            out.append(reg)
    return [_lower_layer(p, r, cfg) for r in _merge_regions(p, out, cfg)]


def _merge_regions(p: np.ndarray, regs: list, cfg: PerceptionConfig) -> list:
    """A region lying over a larger one within a few noise widths of its height is the same surface (its noisy
    tail, or thin objects on it): merge it into the larger one (which keeps its height)."""
    regs = sorted(regs, key=lambda r: -len(r.idx))
    out: list = []
    for r in regs:
        for b in out:
            if abs(r.z - b.z) < max(0.035, 4.0 * b.sigma, 4.0 * r.sigma) and \
                    _inside_convex(b.hull, p[r.idx[:: max(1, len(r.idx) // 300)], :2], margin=-0.03).mean() > 0.5:
                b.idx = np.concatenate([b.idx, r.idx])
                break
        else:
            out.append(r)
    for b in out:
        b.hull = _hull(p[b.idx, :2])
        cells = np.unique(np.floor(p[b.idx, :2] / cfg.grid).astype(np.int64), axis=0)
        b.area = max(b.area, len(cells) * cfg.grid ** 2)
    return out


def _lower_layer(p: np.ndarray, reg: _Region, cfg: PerceptionConfig, min_cells: int = 6) -> _Region:
    """A flat object lying on a support (a laptop on a chair seat, a book flat on a board) is a second layer of
    upward-facing points 1-3 cm above it, inside the support's height band when the depth noise is about as
    large as the object is thick; the support is the lower layer.

    The per-cell median heights (``cfg.grid`` cells with >= 4 points: precise to sigma / 2 where one point is
    not) are split in two at the best 1-D two-means threshold. Two layers of >= ``min_cells`` cells each, more
    than 1.2 cm apart and by more than 4 times the larger layer's spread of cell medians (a tilted or ramped
    surface gives about 2.7), are a support and what lies on it: the region keeps the lower layer's points,
    height, spread and noise reference (its outline and area stay those of both: the support runs on under the
    object), so the upper layer is searched for objects like anything else standing on the support."""
    xy, z = p[reg.idx, :2], p[reg.idx, 2]
    keys, inv, cnt, med, _ = _cell_stats(xy, z, cfg.grid)
    ok = np.flatnonzero(cnt >= 4)
    if len(ok) < 2 * min_cells:
        return reg
    m = np.sort(med[ok])
    n = len(m)
    c1, c2 = np.cumsum(m), np.cumsum(m ** 2)
    t = np.arange(min_cells, n - min_cells + 1)  # lower layer: m[:t]
    within = (c2[t - 1] - c1[t - 1] ** 2 / t) + (c2[-1] - c2[t - 1] - (c1[-1] - c1[t - 1]) ** 2 / (n - t))
    k = int(t[np.argmin(within)])
    lo, hi = m[:k], m[k:]

    def spread(a):
        return 1.4826 * float(np.median(np.abs(a - np.median(a))))

    sep = float(np.median(hi) - np.median(lo))
    if sep <= 0.012 or sep <= 4.0 * max(spread(lo), spread(hi), 1e-4):
        return reg
    z_mid = float(np.median(lo)) + 0.5 * sep
    keep = med[inv] < z_mid  # points of lower-layer cells (cells with < 4 points by their own median)
    if keep.sum() < 10:
        return reg
    ri = reg.idx[keep]
    zr = float(np.median(p[ri, 2]))
    out = _Region(zr, ri, reg.area, reg.hull, reg.extent)
    out.sigma = max(1.4826 * float(np.median(np.abs(p[ri, 2] - zr))), 0.002)
    out.ref = ri
    log.debug("support at %.3f: lower layer %.3f (%d cells) under a layer %.1f cm higher (%d cells)", reg.z, zr,
              len(lo), 100 * sep, len(hi))
    return out


def _complete(p_obj: np.ndarray, z_base: float, view_dir: np.ndarray | None, col: float,
              top_radius: float = 0.02, noise: float = 0.0):
    """Fill an object's footprint in columns from ``z_base`` to its observed top.

    ``view_dir``: the horizontal direction the sensor(s) that saw the object looked along (unit xy), or None;
    the far side is hidden: the seen footprint is extruded along it until it is as deep as it is wide
    (round/boxy objects). A column's top is the highest point within ``top_radius`` of it (a wall seen from the
    side leaves a few points per column at random heights, whose maximum underestimates the top).

    Returns (volume m^3, com [3], footprint xy points [M, 2], top z).
    """
    from scipy import ndimage

    xy = p_obj[:, :2]
    foot = xy
    if view_dir is not None:
        d = np.asarray(view_dir[:2], float)
        top_seen = bool(view_dir[2])
        perp = np.array([-d[1], d[0]])
        lo_d, hi_d = np.percentile(xy @ d, [2, 98])
        lo_w, hi_w = np.percentile(xy @ perp, [2, 98])
        # the 2nd-98th percentile spread of a surface smeared along the rays by noise sigma is ~4 sigma wider
        depth, width = max(hi_d - lo_d - 4.0 * noise, 0.0), hi_w - lo_w
        # seen from above, the top face shows the depth; seen only from the side, the points lie on the near
        # half (at least half a width is hidden behind them; depth noise along the rays inflates the seen depth)
        ext = width - depth if top_seen else max(width - depth, 0.5 * width)
        if ext > 0.1 * width:
            steps = np.linspace(0.0, ext, 6)
            foot = np.concatenate([xy + s * d for s in steps])
    try:
        hull = _hull(foot)
    except InputError:
        hull = None
    lo = foot.min(axis=0) - col
    hi = foot.max(axis=0) + col
    gx = np.arange(lo[0], hi[0] + col, col)
    gy = np.arange(lo[1], hi[1] + col, col)
    cx, cy = np.meshgrid(gx + col / 2, gy + col / 2, indexing="ij")
    cells = np.stack([cx.ravel(), cy.ravel()], axis=1)
    inside = _inside_convex(hull, cells, margin=0.0) if hull is not None else np.zeros(len(cells), bool)
    # observed tops per column, then the highest within top_radius
    q = np.floor((xy - lo) / col).astype(np.int64)
    key = np.clip(q[:, 0], 0, len(gx) - 1) * len(gy) + np.clip(q[:, 1], 0, len(gy) - 1)
    tops = np.full(len(cells), -np.inf)
    np.maximum.at(tops, key, p_obj[:, 2])
    seen = np.isfinite(tops)
    rr = round(top_radius / col)
    if rr > 0:
        yy, xx = np.mgrid[-rr:rr + 1, -rr:rr + 1]
        disk = xx ** 2 + yy ** 2 <= rr ** 2
        img = np.where(seen, tops, -1e9).reshape(len(gx), len(gy))
        dil = ndimage.maximum_filter(img, footprint=disk, mode="constant", cval=-1e9).ravel()
        tops = np.where(seen, dil, tops)
    inside |= seen
    if not inside.any():
        inside = seen
    if (inside & ~seen).any():
        t = cKDTree(cells[seen])
        _, j = t.query(cells[inside & ~seen])
        tops[inside & ~seen] = tops[seen][j]
    cc = cells[inside]
    hgt = np.maximum(tops[inside] - z_base, col)
    vol_c = hgt * col * col
    vol = float(vol_c.sum())
    com = np.array([(cc[:, 0] * vol_c).sum() / vol, (cc[:, 1] * vol_c).sum() / vol,
                    z_base + float((0.5 * hgt * vol_c).sum() / vol)])
    return vol, com, cc, float(z_base + hgt.max())


def _ball(q: np.ndarray, z_base: float, view_dir: np.ndarray | None, noise: float, support: np.ndarray | None,
          cfg: PerceptionConfig) -> tuple[float, float, float] | None:
    """(cx, cy, r) of the sphere resting on the surface at ``z_base`` that the object's points ``q`` lie on, or
    None when they do not show a ball.

    The sphere touches the support (centre z = z_base + r): the algebraic fit, linear in (cx, cy, r,
    k = cx^2 + cy^2), |p - (cx, cy, z_base)|^2 = 2 x cx + 2 y cy + 2 (z - z_base) r - k, is refined by Gauss-Newton
    on the distances to the sphere (the algebraic fit weighs the far points more: on the TUM globe it gives
    r = 0.197 m at RMS 2.25 cm, the distance fit r = 0.204 m at 1.21 cm). It is a ball when the RMS residual is
    small for r and for the depth noise ``noise`` (sigma, m), the seen top is about 2r above the support, the
    extent across the view ``view_dir`` (the larger horizontal extent without one) is about 2r (only the near
    half is seen along it), the points are spread over the sphere (not a flat patch) and the centre is over
    ``support`` (polygon, with ``cfg.support_margin``; None: anywhere): the outline as it reaches under the
    object (``_reach_under``), since a ball hides the board behind it (the TUM globe's centre is 0.15 m past the
    seen end of the cabinet top it stands on)."""
    if len(q) < cfg.min_object_points:
        return None
    x, y, z = q[:, 0], q[:, 1], q[:, 2] - z_base
    a = np.stack([2.0 * x, 2.0 * y, 2.0 * z, -np.ones(len(q))], axis=1)
    sol = np.linalg.lstsq(a, x * x + y * y + z * z, rcond=None)[0]
    cx, cy, r = (float(v) for v in sol[:3])
    for _ in range(10):
        if not 2.0 * cfg.voxel < r < cfg.max_object_extent:
            return None
        v = q - np.array([cx, cy, z_base + r])
        d = np.linalg.norm(v, axis=1)
        u = v / np.maximum(d, 1e-9)[:, None]
        step = np.linalg.lstsq(np.stack([u[:, 0], u[:, 1], u[:, 2] + 1.0], axis=1), d - r, rcond=None)[0]
        cx, cy, r = cx + float(step[0]), cy + float(step[1]), r + float(step[2])
        if np.abs(step).max() < 1e-5:
            break
    if not 2.0 * cfg.voxel < r < cfg.max_object_extent:
        return None
    v = q - np.array([cx, cy, z_base + r])
    d = np.linalg.norm(v, axis=1)
    rms = float(np.sqrt(np.mean((d - r) ** 2)))
    if rms > cfg.ball_rms * r or rms > cfg.ball_rms_noise * noise + cfg.ball_rms_floor:
        return None
    lo, hi = cfg.ball_height
    if not lo <= (float(q[:, 2].max()) - z_base) / (2.0 * r) <= hi:
        return None
    if view_dir is not None:
        across = float(np.ptp(q[:, :2] @ np.array([-view_dir[1], view_dir[0]])))
    else:
        across = float(_principal_extents(q).max())
    lo, hi = cfg.ball_width
    if not lo <= across / (2.0 * r) <= hi:
        return None
    if float(np.linalg.norm((v / np.maximum(d, 1e-9)[:, None]).mean(axis=0))) > cfg.ball_coverage:
        return None
    if support is not None and not _inside_convex(support, np.array([[cx, cy]]), -cfg.support_margin)[0]:
        return None
    return cx, cy, r


def _reach_under(surfaces: list, si: int, panels: list, foot: np.ndarray, com: np.ndarray, rad: float,
                 cfg: PerceptionConfig) -> None:
    """Support ``si`` (``surfaces[1 + si]``; none below 0) grown, in place, under the centre of mass ``com`` of an
    object resting on it where its outline misses it, with the object's footprint ``foot`` within ``rad``."""
    if si < 0:
        return
    poly = np.asarray(surfaces[1 + si].polygon)
    if _inside_convex(poly, com[None, :2], margin=0.0)[0]:
        return
    under = foot[np.linalg.norm(foot - com[:2], axis=1) <= rad]
    grown = _simplify_convex(_hull(np.concatenate([poly, under, com[None, :2]])), cfg.max_support_vertices)
    surfaces[1 + si] = _replace(surfaces[1 + si], polygon=grown, blocked=_edge_blocked(grown, panels))


def _view_direction(q: np.ndarray, eyes: np.ndarray | None, tree: cKDTree | None,
                    noise_k: float = 0.0) -> np.ndarray | None:
    """(dx, dy, top seen) or None: the unit horizontal direction along which the sensors that saw the points
    ``q`` looked at them, and 1.0 when one of them was above the object's top (it saw the top face).

    An eye saw the object when the segment from it to the object's centroid passes no other scan point
    (stopping short of the object); views from opposite sides cancel (then nothing is hidden behind)."""
    if eyes is None or len(eyes) == 0:
        return None
    c = q.mean(axis=0)
    r = 0.5 * float(np.ptp(q[:, :2], axis=0).max()) + 0.04
    dirs, top_z = [], []
    for e in eyes:
        v = c - e
        L = float(np.linalg.norm(v))
        h = np.linalg.norm(v[:2])
        if L < 1e-6 or h < 1e-6:
            continue
        stop = r + 3.0 * noise_k * L ** 2  # the object's own points scatter along the ray by the depth noise
        if len(eyes) > 1 and tree is not None and L > stop + 0.05:
            t = np.arange(0.3, L - stop, 0.015)
            if len(t):
                d, _ = tree.query(e + t[:, None] * (v / L), distance_upper_bound=0.012)
                if np.isfinite(d).any():
                    continue
        dirs.append(v[:2] / h)
        top_z.append(e[2])
    if not dirs:
        return None
    s = np.sum(dirs, axis=0)
    n = float(np.linalg.norm(s))
    if n < 0.5 * len(dirs):
        return None
    return np.array([s[0] / n, s[1] / n, float(any(ez > q[:, 2].max() + 0.01 for ez in top_z))])


def _cell_stats(xy: np.ndarray, z: np.ndarray, cs: float):
    """Per occupied ``cs`` cell: keys [C, 2], point->cell index [N], count, median z, 90th-percentile z."""
    q = np.floor(xy / cs).astype(np.int64)
    keys, inv, cnt = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.lexsort((z, inv))
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    zs = z[order]
    med = 0.5 * (zs[start + (cnt - 1) // 2] + zs[start + cnt // 2])
    p90 = zs[start + np.floor(0.9 * (cnt - 1)).astype(np.int64)]
    return keys, inv, cnt, med, p90


def _local_sigma(xy: np.ndarray, ref_xy: np.ndarray, ref_z: np.ndarray, z0: float, block: float,
                 fallback: float) -> np.ndarray:
    """Robust spread (1.4826 MAD) of the support's own inlier heights ``ref_z`` per ``block`` xy block, at each
    point ``xy`` (blocks without inliers, e.g. under an object, take the nearest measured block)."""
    if len(ref_z) < 8:
        return np.full(len(xy), fallback)
    q = np.floor(ref_xy / block).astype(np.int64)
    keys, inv, cnt = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    d = np.abs(ref_z - z0)
    order = np.lexsort((d, inv))
    st = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    md = d[order][st + (cnt - 1) // 2]
    ok = cnt >= 8
    if not ok.any():
        return np.full(len(xy), fallback)
    sig = np.maximum(1.4826 * md[ok], 0.5 * fallback)
    cen = (keys[ok] + 0.5) * block
    return sig[cKDTree(cen).query(xy)[1]]


def _height_objects(p: np.ndarray, idx: np.ndarray, z0: float, sigma0: float, ref: np.ndarray,
                    cfg: PerceptionConfig):
    """Objects on one support from a height map of the points ``idx`` above it.

    A ``cfg.obj_cell`` cell is raised when its median height exceeds the support by more than the measured
    noise of the support's own points (MAD per block, divided by sqrt(points in the cell)) and at least
    ``cfg.min_object_height``. Raised cells are grouped 8-connected; neighbouring cells join only when their
    tops (90th percentile) differ by less than ``cfg.split_dz`` (touching objects of different heights, stacks,
    split). Returns a list of point-index arrays (one per component, all points of its cells).
    """

    if len(idx) == 0:
        return []
    xy, z = p[idx, :2], p[idx, 2]
    sig = _local_sigma(xy, p[ref, :2], p[ref, 2], z0, 0.15, sigma0)
    keys, inv, cnt, med, p90 = _cell_stats(xy, z, cfg.obj_cell)
    sig_c = np.zeros(len(keys))
    np.maximum.at(sig_c, inv, sig)
    thr = np.maximum(cfg.min_object_height, 3.0 * 1.25 * sig_c / np.sqrt(cnt))
    raised = (med - z0 > thr) & (cnt >= 2)
    raised |= (p90 - z0 > np.maximum(0.05, 4 * sig_c)) & (cnt >= 3)
    if not raised.any():
        return []
    rk = keys[raised]
    top = p90[raised]
    observed = set(map(tuple, keys.tolist()))
    k0 = rk.min(axis=0)
    g = rk - k0
    img = -np.ones(tuple(g.max(axis=0) + 1), np.int64)
    img[g[:, 0], g[:, 1]] = np.arange(len(rk))
    rows, cols = [], []
    near = ((1, 0), (0, 1), (1, 1), (1, -1))
    gap = ((2, 0), (0, 2), (2, 1), (1, 2), (2, -1), (1, -2), (2, 2), (2, -2))
    for dx, dy in near + gap:
        nb = g + np.array([dx, dy])
        ok = (nb[:, 0] >= 0) & (nb[:, 1] >= 0) & (nb[:, 0] < img.shape[0]) & (nb[:, 1] < img.shape[1])
        j = np.full(len(g), -1)
        j[ok] = img[nb[ok, 0], nb[ok, 1]]
        ok = j >= 0
        i = np.flatnonzero(ok)
        j = j[ok]
        dz = np.abs(top[i] - top[j])
        tol = np.maximum(cfg.split_dz, 0.35 * (np.minimum(top[i], top[j]) - z0))
        keep = dz < tol
        if (dx, dy) in gap:  # across one unseen cell (a sparsely seen object): only at the same top height, and
            # not where the support itself is seen between them (two objects side by side)
            mid = rk[i] + np.array([dx // 2, dy // 2])
            seen_mid = np.fromiter((tuple(m) in observed for m in mid.tolist()), bool, len(i))
            keep = (dz < 0.5 * cfg.split_dz) & ~seen_mid
        rows.append(i[keep])
        cols.append(j[keep])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    gm = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(rk), len(rk)))
    ncomp, comp = connected_components(gm, directed=False)
    cell_comp = -np.ones(len(keys), np.int64)
    cell_comp[np.flatnonzero(raised)] = comp
    _grow_thin(keys, med - z0, thr, cell_comp, ncomp, cfg.grow_rings, p90 - z0)
    pc = cell_comp[inv]
    out = []
    order = np.argsort(pc, kind="stable")
    splits = np.flatnonzero(np.diff(pc[order])) + 1
    for members in np.split(order, splits):
        if len(members) == 0 or pc[members[0]] < 0:
            continue
        c = idx[members]
        q = p[c]
        ext = np.ptp(q[:, :2], axis=0).max()
        hgt = q[:, 2].max() - z0
        if len(c) < cfg.min_object_points or ext < cfg.min_object_extent:
            continue
        # significance: the mean height above the support against the support's noise (sigma / sqrt(n))
        s_m = float(np.median(sig[members]))
        if (q[:, 2].mean() - z0) * math.sqrt(len(c)) < 8.0 * s_m or hgt < 1.5 * cfg.min_object_height:
            continue
        # points at the support's own height in the border cells belong to the support (not for thin objects,
        # whose points reach down into the support's noise band); a component reaching high with too few points
        # above that band is the support's noise and a few stray points (depth noise scatters a neighbour's points
        # along the rays over the support), not an object
        low = q[:, 2] - z0 < np.maximum(cfg.min_object_height, 2.0 * sig[members])
        if hgt > 4.0 * max(cfg.min_object_height, 2.0 * s_m):
            if (~low).sum() < cfg.min_object_points:
                continue
            c = c[~low]
        out.append(c)
    # merge a component into a touching taller one when it is tiny (edge fragments of one object)
    return out


def _merge_fragments(p: np.ndarray, comps: list, z0: float, cfg: PerceptionConfig) -> list:
    """Join components whose points touch in 3-D (closer than ``cfg.fragment_gap``) when their tops agree (within
    ``cfg.split_dz`` or a third of the lower one's height) and the union stays object-sized: a sparsely seen
    object falls apart in the height map where noise leaves its cells empty or uneven.

    A top is the 95th percentile of a component's heights, or its highest point: a fragment of few points (a
    sliver of a face seen from the side, sparse at range) has its 95th percentile well under the face's top
    edge, which its highest points still share with the rest of the face (within ``cfg.split_dz``)."""
    if len(comps) < 2:
        return comps
    lab = np.concatenate([np.full(len(c), i) for i, c in enumerate(comps)])
    pts = p[np.concatenate(comps)]
    pairs = cKDTree(pts).query_pairs(cfg.fragment_gap, output_type="ndarray")
    if len(pairs) == 0:
        return comps
    a, b = lab[pairs[:, 0]], lab[pairs[:, 1]]
    cand = {(min(x, y), max(x, y)) for x, y in zip(a[a != b].tolist(), b[a != b].tolist())}
    top = [float(np.percentile(p[c, 2], 95)) - z0 for c in comps]
    peak = [float(p[c, 2].max()) - z0 for c in comps]
    parent = list(range(len(comps)))
    find = partial(_find, parent)

    members = {i: [i] for i in range(len(comps))}
    for x, y in sorted(cand):
        rx, ry = find(x), find(y)
        if rx == ry:
            continue
        if abs(top[x] - top[y]) > max(cfg.split_dz, 0.35 * min(top[x], top[y])) and \
                abs(peak[x] - peak[y]) > cfg.split_dz:
            continue
        xy = p[np.concatenate([comps[k] for k in members[rx] + members[ry]]), :2]
        if np.ptp(xy, axis=0).max() > cfg.max_fragment_union:
            continue
        parent[rx] = ry
        members[ry] += members.pop(rx)
    return [np.concatenate([comps[k] for k in ms]) for ms in members.values()]


def _continue_into(p: np.ndarray, c: np.ndarray, extra: np.ndarray, radius: float) -> np.ndarray:
    """The object ``c`` (point indices) with the points of ``extra`` that connect to it through chains of points
    closer than ``radius`` and lie no higher than its own top: the rest of an object that the search region cut
    off."""
    if len(extra) == 0:
        return c
    extra = extra[p[extra, 2] <= p[c, 2].max() + 0.01]
    if len(extra) == 0:
        return c
    allp = np.concatenate([c, extra])
    lab = _clusters(p[allp], radius)
    keep = np.isin(lab[len(c):], np.unique(lab[: len(c)]))
    return np.concatenate([c, extra[keep]])


def _split_rim(p: np.ndarray, comps: list, hull: np.ndarray, cfg: PerceptionConfig, d_max: float = 0.03) -> list:
    """A component longer than any object (``cfg.max_object_extent``) that runs along the support's outline (the
    foot of a back panel, a board's noisy edge) with something attached to it (a book lying against the back) is
    split: the clusters (``cfg.cluster_radius``) of its points farther than ``d_max`` from the outline that are
    large enough to be something in their own right (>= 4 x ``cfg.min_object_points``: what is left of a panel's
    noise is not) become components of their own, judged like any other; the rest stays one piece."""
    out = []
    for c in comps:
        q = p[c]
        if np.ptp(q[:, :2], axis=0).max() <= cfg.max_object_extent:
            out.append(c)
            continue
        rim = _outline_distance(q, hull) < d_max
        if rim.mean() < 0.2 or (~rim).sum() < cfg.min_object_points:
            out.append(c)
            continue
        rest = c[~rim]
        lab = _clusters(p[rest], cfg.cluster_radius)
        pieces = [rest[lab == j] for j in np.unique(lab)]
        big = [x for x in pieces if len(x) >= 4 * cfg.min_object_points]
        out.append(np.concatenate([c[rim]] + [x for x in pieces if len(x) < 4 * cfg.min_object_points]))
        out += big
    return out


def _lift_onto_boards(p: np.ndarray, comps: list, z0: float, boards: list, cfg: PerceptionConfig,
                      touch: float = 0.05) -> tuple[list, list, list]:
    """A component on a lower support that climbs a board's front and goes on above the board (a cabinet's
    front face with a globe on the cabinet's top, where the globe hides the top so that the board's seen
    outline stops short of it) is two things: what lies above the board rests on the board, and the face
    below, reaching the board's height and carrying what lies on it, is the board's furniture (its front or
    side). ``boards``: (support index, height, hull, band) of the higher supports, lowest first. A component
    is cut at a board when it has points well below the board (``cfg.min_object_points`` or more), at least
    as many above it, a top edge at the board's height (``cfg.min_object_points`` points in its band: the
    face reaching the board), and the lowest of those above it lie where the board is: on its rectangle
    continued in line past its seen ends by up to half the largest object extent (the board goes on under
    what hides it; across the board only ``touch``), or within ``touch`` of the footprint of what was lifted
    onto it already (the board goes on under that too). Returns (the components left whole, [(points lifted,
    support index)], [the faces below the cuts])."""
    left, lifted, faces = list(comps), [], []
    regions = {}
    for si, zb, hull, band in boards:
        cx, cy, sx, sy, yaw = _min_area_rect(hull)
        reach = 0.5 * cfg.max_object_extent  # what hides the board's end hides at most its own extent
        sx, sy = (sx + 2 * reach, sy + 2 * touch) if sx >= sy else (sx + 2 * touch, sy + 2 * reach)
        regions[si] = [(rect_polygon(cx, cy, sx, sy, yaw), 0.0)]
    n_min = cfg.min_object_points

    def above_board(c, si, zb, band):  # the points of c above board si when c is cut there, else None
        zc = p[c, 2]
        up = zc > zb + band
        if zb < z0 + 0.15 or up.sum() < n_min or (zc < zb - band).sum() < n_min:
            return None
        foot = up & (zc < zb + band + 0.05)
        if not foot.any() or (np.abs(zc - zb) < band).sum() < n_min:
            return None  # nothing above, or no top edge of a face reaching the board
        fxy = p[c[foot], :2]
        return up if any(_inside_convex(poly, fxy, margin=m).any() for poly, m in regions[si]) else None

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


def _voxel_colours(colors: np.ndarray | None, inv: np.ndarray, nv: int) -> np.ndarray | None:
    """[nv, 3] mean colour (0-1) of the input points in each voxel, or None when the cloud has no colour."""
    if colors is None:
        return None
    cnt = np.bincount(inv, minlength=nv).astype(np.float64)[:, None]
    return np.stack([np.bincount(inv, weights=colors[:, k], minlength=nv) for k in range(3)], axis=1) / \
        np.maximum(cnt, 1.0)


def _chroma(col: np.ndarray) -> np.ndarray:
    """[N, 2] chromaticity (r, g over r + g + b): colour without brightness, so that a shadow on a support
    reads as the support's colour."""
    return col[:, :2] / np.maximum(col.sum(axis=1, keepdims=True), 1e-3)


def _colour_objects(p: np.ndarray, sup: np.ndarray, col: np.ndarray | None, cfg: PerceptionConfig,
                    min_chroma: float = 0.06, min_area: float = 0.01, min_fill: float = 0.5) -> list:
    """Flat things lying on a support (a magazine, a sheet of paper): too thin for the depth noise to tell
    from the support's top, but of a clearly different colour. Among the support's points (``sup``, in its
    height band), those whose chromaticity is more than ``min_chroma`` off the support's saturation axis (the
    line from grey through the support's median chromaticity: shade, highlights and a fabric's sheen change
    the saturation of the support's own colour, not its hue; an orange thing on a beige top goes unseen),
    clustered (``cfg.cluster_radius``), become objects when a cluster is of object size: a footprint of
    at least ``min_area`` and at most ``cfg.max_object_extent`` across, filling at least ``min_fill`` of its
    rectangle (a compact sheet, not a stripe of edge colour or a scatter of pattern). Nothing without colour.
    Returns [point indices]."""
    if col is None or len(sup) < 4 * cfg.min_object_points:
        return []
    ch = _chroma(col[sup])
    med = np.median(ch, axis=0)
    axis = med - 1.0 / 3.0  # the support's saturation axis: from grey through its own chromaticity
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-3 else np.array([1.0, 0.0])
    d = ch - med
    off = np.abs(d @ np.array([-axis[1], axis[0]])) > min_chroma  # across the axis: another hue
    cand = sup[off]
    if len(cand) < 4 * cfg.min_object_points:
        return []
    lab = _clusters(p[cand], cfg.cluster_radius)
    out = []
    for j in np.unique(lab):
        c = cand[lab == j]
        if len(c) < 4 * cfg.min_object_points:
            continue
        _, _, sx, sy, _ = _min_area_rect(p[c, :2])
        cells = len(np.unique(np.floor(p[c, :2] / cfg.obj_cell).astype(np.int64), axis=0)) * cfg.obj_cell ** 2
        if max(sx, sy) > cfg.max_object_extent or min(sx, sy) < cfg.min_object_extent or cells < min_area or \
                cells < min_fill * sx * sy:
            continue
        out.append(c)
    return out


def _high_rim(p: np.ndarray, cand: np.ndarray, r, z_high: float, cs: float) -> np.ndarray:
    """[len(cand)] bool: candidates in ``cs`` cells on or beyond the rim of board ``r`` (outside its outline
    shrunk by 3 cm) that reach ``z_high`` (near the top of the search, under the board above): a back or side panel
    rising to the next board, seen only from the front (the board hides it below)."""
    if len(cand) == 0:
        return np.zeros(0, bool)
    kc = np.floor(p[cand, :2] / cs).astype(np.int64)
    keys, inv = np.unique(kc, axis=0, return_inverse=True)
    inv = inv.ravel()
    top = np.full(len(keys), -np.inf)
    np.maximum.at(top, inv, p[cand, 2])
    rim = ~_inside_convex(r.hull, (keys + 0.5) * cs, margin=0.03)
    return (rim & (top > z_high))[inv]


def _grow_thin(keys: np.ndarray, h: np.ndarray, thr: np.ndarray, cell_comp: np.ndarray, ncomp: int,
               rings: int, top: np.ndarray, thin: float = 0.06) -> None:
    """Grow the components (``cell_comp`` >= 0, in place) into neighbouring unraised cells whose median height
    ``h`` above the support is nearer the component's level than the support's: a thin object (plate, book,
    laptop) is sparsely seen and noisy, and its border cells or cells with one point miss the noise threshold
    ``thr``; only components whose mean cell height is under ``thin`` (and top ``top``, per cell, under twice
    that) grow (taller objects have all their cells
    raised already, and a grown backrest would swallow what stands beside it)."""
    if ncomp == 0 or rings <= 0:
        return
    m = cell_comp >= 0
    lvl = np.zeros(ncomp)
    cnt = np.bincount(cell_comp[m], minlength=ncomp)
    np.add.at(lvl, cell_comp[m], h[m])
    lvl = lvl / np.maximum(cnt, 1)
    hi = np.zeros(ncomp)
    np.maximum.at(hi, cell_comp[m], top[m])
    lvl = np.where(hi < 2.0 * thin, lvl, np.inf)  # anything reaching higher is not thin
    k0 = keys.min(axis=0)
    g = keys - k0
    img = -np.ones(tuple(g.max(axis=0) + 3), np.int64)  # one cell of padding on each side
    img[g[:, 0] + 1, g[:, 1] + 1] = np.arange(len(keys))
    nb8 = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))
    for _ in range(rings):
        free = np.flatnonzero(cell_comp < 0)
        if len(free) == 0:
            break
        gf = g[free] + 1
        prop = -np.ones(len(free), np.int64)
        for dx, dy in nb8:
            j = img[gf[:, 0] + dx, gf[:, 1] + dy]
            lab = np.where(j >= 0, cell_comp[np.maximum(j, 0)], -1)
            prop = np.where((prop < 0) & (lab >= 0), lab, prop)
        ok = prop >= 0
        hf, lv = h[free[ok]], lvl[prop[ok]]
        ok[ok] = (hf > np.minimum(0.5 * lv, thr[free[ok]])) & (hf > 0.004) & (hf < 1.5 * lv + 0.01) & (lv < thin)
        if not ok.any():
            break
        cell_comp[free[ok]] = prop[ok]
    # thin components that now touch at the same level are one object (a noisy book or plate seen in pieces)
    parent = np.arange(ncomp)
    find = partial(_find, parent)

    a_idx = np.flatnonzero(cell_comp >= 0)
    ga = g[a_idx] + 1
    for dx, dy in nb8[:1] + nb8[2:3] + nb8[4:6]:
        j = img[ga[:, 0] + dx, ga[:, 1] + dy]
        ok = j >= 0
        la, lb = cell_comp[a_idx[ok]], cell_comp[np.maximum(j[ok], 0)]
        sel = (lb >= 0) & (la != lb)
        for x, y in set(zip(la[sel].tolist(), lb[sel].tolist())):
            if lvl[x] < thin and lvl[y] < thin and abs(lvl[x] - lvl[y]) < 0.5 * max(lvl[x], lvl[y]):
                parent[find(x)] = find(y)
    roots = np.array([find(i) for i in range(ncomp)])
    m = cell_comp >= 0
    cell_comp[m] = roots[cell_comp[m]]


def _wall_cells(p: np.ndarray, cand: np.ndarray, z0: float, band: float, cs: float,
                head: float | None = None) -> np.ndarray:
    """[len(cand)] bool: candidates in ``cs`` xy cells that a vertical structure runs through, i.e. cells with
    points both just below the support's board (under its noise band) and just above it: side and back panels
    pass the boards, an object standing on a board has only the board (and empty space) below it.

    ``head``: the clearance to the board above (None: nothing above). A panel runs on up to that board; the
    front face of a counter or table under an object standing at its edge stops at the top, so without a board
    above nothing is a wall, and a line of such cells is one only where the structure reaches the board above."""
    if head is None:
        return np.zeros(len(cand), bool)
    z = p[:, 2]
    lo = np.flatnonzero((z < z0 - band - 0.012) & (z > z0 - band - 0.06))
    if len(lo) == 0 or len(cand) == 0:
        return np.zeros(len(cand), bool)
    zc = z[cand]
    hi = cand[(zc > z0 + band + 0.012) & (zc < z0 + band + 0.06)]
    if len(hi) == 0:
        return np.zeros(len(cand), bool)
    k_lo = set(map(tuple, np.floor(p[lo, :2] / cs).astype(np.int64).tolist()))
    k_hi = set(map(tuple, np.floor(p[hi, :2] / cs).astype(np.int64).tolist())) & k_lo
    if not k_hi:
        return np.zeros(len(cand), bool)
    # a panel is a line of such cells; a support's edge face under an object at the edge is as short as the object
    from scipy import ndimage

    kk = np.array(sorted(k_hi), np.int64)
    g = kk - kk.min(axis=0)
    img = np.zeros(tuple(g.max(axis=0) + 1), bool)
    img[g[:, 0], g[:, 1]] = True
    lab, n = ndimage.label(img, structure=np.ones((3, 3)))
    lk = lab[g[:, 0], g[:, 1]]
    kc = np.floor(p[cand, :2] / cs).astype(np.int64)
    # the highest candidate per line cell: a panel reaches the board above
    cell_of = {tuple(k): lk[i] for i, k in enumerate(kk.tolist())}
    ln = np.fromiter((cell_of.get(tuple(k), 0) for k in kc.tolist()), np.int64, len(cand))
    ztop = np.full(n + 1, -np.inf)
    np.maximum.at(ztop, ln, zc)
    long_ = [j for j in range(1, n + 1) if np.ptp(g[lk == j], axis=0).max() * cs + cs >= 0.15
             and ztop[j] > z0 + head - 0.05]
    return np.isin(ln, long_) & (ln > 0)


def _poly_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _cells_with_points_between(p: np.ndarray, q: np.ndarray, z_lo: float, z_hi: float, cs: float) -> float:
    """Share of the ``cs`` xy cells of the points ``q`` that hold a scan point ``p`` with ``z_lo < z < z_hi``."""
    kq = np.unique(np.floor(q[:, :2] / cs).astype(np.int64), axis=0)
    lo_q, hi_q = kq.min(axis=0), kq.max(axis=0)
    z = p[:, 2]
    m = (z < z_hi) & (z > z_lo)
    m &= (p[:, 0] >= lo_q[0] * cs) & (p[:, 0] < (hi_q[0] + 1) * cs) & (p[:, 1] >= lo_q[1] * cs) & \
        (p[:, 1] < (hi_q[1] + 1) * cs)
    if not m.any():
        return 0.0
    kb = set(map(tuple, np.floor(p[m, :2] / cs).astype(np.int64).tolist()))
    return float(np.mean([tuple(k) in kb for k in kq.tolist()]))


def _below_share(p: np.ndarray, q: np.ndarray, z0: float, band: float, cs: float, depth: float = 0.2) -> float:
    """Share of the ``cs`` xy cells of the points ``q`` under which scan points continue below the support's
    board (between ``band`` + 1.5 cm and ``depth`` under its height): a structure passing the board level."""
    depth = min(depth, z0 - 0.03)  # not the floor under a bottom board
    return _cells_with_points_between(p, q, z0 - depth, z0 - band - 0.015, cs)


def _outline_distance(xy: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """[N] distance of the points ``xy`` (first two columns used) to the closed polygon ``hull``'s edges."""
    a, b = hull, np.roll(hull, -1, axis=0)
    e = b - a
    l2 = (e ** 2).sum(axis=1) + 1e-12
    x = xy[:, None, :2]
    t = np.clip(((x - a[None]) * e[None]).sum(axis=2) / l2[None], 0.0, 1.0)
    return np.linalg.norm(x - (a[None] + t[..., None] * e[None]), axis=2).min(axis=1)


def _edge_hugging(q: np.ndarray, hull: np.ndarray, d_max: float = 0.03) -> float:
    """Share of the points ``q`` within ``d_max`` of the support outline ``hull`` (either side)."""
    return float(np.mean(_outline_distance(q, hull) < d_max))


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


def _principal_extents(q: np.ndarray) -> np.ndarray:
    """[2] sorted horizontal extents of the points ``q`` along their principal axes (axis-aligned below 3)."""
    xy = q[:, :2] - q[:, :2].mean(axis=0)
    if len(q) < 3:
        return np.sort(np.ptp(q[:, :2], axis=0))
    _, vec = np.linalg.eigh(np.cov(xy.T))
    return np.sort(np.ptp(xy @ vec, axis=0))


def _is_panel(q: np.ndarray, z0: float) -> bool:
    """A thin vertical slab: a panel, or a backrest (wide, thin for its width, tall)."""
    e = _principal_extents(q)
    h = q[:, 2].max() - z0
    return bool((e[0] < 0.07 and e[1] > 0.25 and h > 0.2) or (e[0] < 0.25 * e[1] and e[1] > 0.3 and h > 0.3))


def _edge_blocked(poly: np.ndarray, panel_xy: list) -> np.ndarray:
    """Edge i of ``poly`` is blocked when panel points lie along more than half of it (within 6 cm)."""
    out = np.zeros(len(poly), bool)
    if not panel_xy:
        return out
    xy = np.concatenate(panel_xy)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        L = float(np.linalg.norm(e))
        if L < 0.1:
            continue
        t = (xy - a) @ e / L
        d = np.abs((xy - a) @ np.array([-e[1], e[0]]) / L)
        m = (d < 0.06) & (t >= 0) & (t <= L)
        if m.any():
            cov = len(np.unique(np.floor(t[m] / 0.02))) * 0.02 / L
            out[i] = cov > 0.5
    return out


def _top_board_outline(p: np.ndarray, supports: list, i: int) -> np.ndarray:
    """The outline (convex, CCW) that the top board ``i`` of a piece of furniture (nothing above it) reaches: its
    seen hull grown to the hulls of the boards below it (lower, overlapping in xy). A shelf's boards share one
    footprint; its top board, about as high as the sensors, is seen at a grazing angle and, where objects stand
    on it, shows only its front strip, while the boards below, seen into from the front (each in part: objects
    hide their backs), together show how wide and deep the shelf is. Under a board above, what lies past a
    board's seen outline is bounded by the compartment (panels, the back) and the outline stays the seen one."""
    r = supports[i]
    low = [s.hull for s in supports if s.z < r.z - 0.08 and (_inside_convex(s.hull, r.hull, margin=-0.02).any()
                                                             or _inside_convex(r.hull, s.hull, margin=-0.02).any())]
    if not low:
        return r.hull
    return _hull(np.concatenate([r.hull] + low))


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
    z = p[:, 2]
    order = sorted(range(len(supports)), key=lambda i: -supports[i].z)
    boards: list = []  # the supports done so far (higher ones): (index, height, hull, band)
    head = []
    for i, r in enumerate(supports):
        hz = cfg.max_headroom
        for s in supports:
            if s.z > r.z + 0.08 and (_inside_convex(s.hull, r.hull, margin=-0.02).any()
                                     or _inside_convex(r.hull, s.hull, margin=-0.02).any()
                                     or _inside_convex(r.hull, p[s.idx[:: max(1, len(s.idx) // 300)], :2],
                                                       margin=0.02).any()):
                hz = min(hz, s.z - r.z - 0.06)  # below the board above (thickness + noise)
        head.append(hz)
    outline = [_top_board_outline(p, supports, i) if head[i] >= cfg.max_headroom else r.hull
               for i, r in enumerate(supports)]
    for si in order:
        r = supports[si]
        band = max(cfg.plane_tol, 3.0 * r.sigma)
        below_only = eyes is not None and len(eyes) > 0 and bool((eyes[:, 2] < r.z).all())
        zl = z > r.z - band
        pool = np.flatnonzero(zl & (z < r.z + head[si]) & ~taken)
        cand = pool
        # the support's seen outline misses what objects hide (an object at a corner cuts the corner off the
        # hull): look a little wider, and accept a component outside the outline only when nothing of the
        # furniture continues below it (a neighbouring chair back or panel does)
        # an open top (nothing above it: a table, a counter) is rectangular more often than not: an object
        # hiding a whole corner of it lies within the rectangle of the seen outline even where it is beyond the
        # search margin of the outline (in a shelf the panels bound the boards)
        rect = rect_polygon(*_min_area_rect(r.hull)) if head[si] >= cfg.max_headroom else r.hull
        in_search = _inside_convex(outline[si], p[cand, :2], margin=-cfg.support_search) | \
            _inside_convex(rect, p[cand, :2], margin=-cfg.support_margin)
        cand = cand[in_search]
        # just past the search region, above the band: where an object accepted on an open top continues (it
        # overhangs the hidden edge)
        past = pool[~in_search & (z[pool] > r.z + band)] if head[si] >= cfg.max_headroom else pool[:0]
        past = past[_inside_convex(rect, p[past, :2], margin=-cfg.support_search)]
        inside = _inside_convex(r.hull, p[cand, :2], margin=-0.02)
        sup = cand[inside & (np.abs(z[cand] - r.z) < band)]
        wall = _wall_cells(p, cand, r.z, band, cfg.obj_cell, head[si] if head[si] < cfg.max_headroom else None)
        if head[si] < cfg.max_headroom:
            wall |= _high_rim(p, cand, r, r.z + head[si] - 0.02, cfg.obj_cell)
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
                        or _sparse(q, cfg) or _is_panel(q, supports[sj].z):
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
            _, fc = np.unique(np.floor(q[:, :2] / cfg.grid).astype(np.int64), axis=0, return_counts=True)
            foot = int((fc >= 3).sum()) * cfg.grid ** 2
            big = foot > 0.5 * max(r.area, _poly_area(r.hull)) or (ext > 0.45 and q[:, 2].max() > r.z + head[si] - 0.03)
            # a piece of a back or side panel: reaching up to the board above, along the board's outline or
            # outside it
            hug = _edge_hugging(q, r.hull)
            wallpiece = head[si] < cfg.max_headroom and q[:, 2].max() > r.z + head[si] - 0.04 and \
                (hug > 0.6 or _inside_convex(r.hull, q[:, :2], margin=0.0).mean() < 0.5)
            # the board's own front edge (a board seen from below and above at once reads a little low), or on
            # a board that every sensor saw from below, its underside's noise reaching into the board
            edge = q[:, 2].max() - r.z < 0.03 and hug > 0.7 or \
                (below_only and q[:, 2].max() - r.z < cfg.min_height_seen_from_below)
            # in a shelf (a board above), something the scan shows continuing under the board (a panel, a post)
            # passes the board level
            through = head[si] < cfg.max_headroom and _below_share(p, q, r.z, band + 0.015, cfg.obj_cell) > 0.5
            if _is_panel(q, r.z) or ext > cfg.max_object_extent or big or _sparse(q, cfg) or wallpiece or edge \
                    or through:
                if log.isEnabledFor(logging.DEBUG):
                    log.debug("furniture on support %d: n %d xy %s z %.3f-%.3f panel %s ext %.2f big %s sparse %s "
                              "wall %s edge %s through %s foot %.3f area %.3f", si, len(c), np.round(q[:, :2].mean(axis=0), 2), q[:, 2].min(),
                              q[:, 2].max(), _is_panel(q, r.z), ext, big, _sparse(q, cfg), wallpiece, edge, through, foot,
                              max(r.area, _poly_area(r.hull)))
                if _is_panel(q, r.z):
                    panels[si].append(q[:, :2])
                taken[c] = True
                continue
            # an object mostly outside the support is something else (a neighbouring piece of furniture), unless
            # it reaches over the outline and nothing continues below it
            near_m = _inside_convex(outline[si], q[:, :2], margin=-cfg.support_margin) | \
                _inside_convex(rect, q[:, :2], margin=-cfg.support_margin)
            near = float(near_m.mean())
            ins = (_inside_convex(r.hull, q[near_m, :2], margin=0.0) | _inside_convex(rect, q[near_m, :2], 0.0)).mean() \
                if near_m.any() else 0.0
            # on an open top, something with its centre over the top's rectangle (within the margin by which the
            # seen outline falls short of the edges) rests there, over a corner it hides or overhanging an edge
            # (the top's side face or a leg continues below that part), unless it runs along the outline (a
            # backrest) or the scan shows a structure continuing below nearly all of it
            below = _below_share(p, q, r.z, band, cfg.obj_cell) if ins < 0.4 else 0.0
            over = head[si] >= cfg.max_headroom and below < 0.75 and _edge_hugging(q, r.hull) < 0.3 and \
                _inside_convex(rect, q[:, :2].mean(axis=0)[None], margin=-cfg.support_margin)[0]
            if ins < 0.4 and not over and (near < 0.05 or below > 0.25):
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
    band = max(cfg.plane_tol, 3.0 * floor_sigma)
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
        if base > cfg.min_unseen_support_height and len(c) >= 4 * cfg.min_object_points and \
                _resting_shape(q, base, cfg) and _nothing_below(p, q, band, base, cfg.obj_cell):
            # held above the floor by something the scan does not show (a table hidden behind other furniture)
            in_obj[c] = True
            objects_pts.append((c, UNSEEN_SUPPORT))
            continue
        lab, cnt = np.unique(struct_top[2][c], return_counts=True)
        main = lab[np.argmax(np.where(lab >= 0, cnt, 0))]
        tall = bool(struct_top[0][main] > zmax + 0.15 or
                    (struct_top[1][main] > 0.45 and ext < 0.5 * struct_top[1][main]))
        if ext > cfg.max_object_extent or zmax > cfg.max_floor_object_height or _is_panel(q, 0.0) \
                or _sparse(q, cfg) or tall:
            in_obj[c] = True  # furniture
            continue
        under = False
        for r in supports:  # under a table or in a shelf: a leg or furniture part (a narrow one, further down)
            reach = 0.3 if ext < 0.15 else 0.2
            if zmax > r.z - reach and _inside_convex(r.hull, q[:, :2], margin=-0.03).mean() > 0.2:
                under = True
                break
        in_obj[c] = True
        if not under:
            objects_pts.append((c, -1))
    is_floor = np.zeros(nv, bool)
    is_floor[cand[~in_obj[cand] & (np.abs(z[cand]) < band)]] = True
    if eyes is not None and len(eyes):  # beyond the sensor's useful range the depth noise makes shapes up
        objects_pts = [(c, si) for c, si in objects_pts
                       if np.linalg.norm(eyes - p[c].mean(axis=0), axis=1).min() <= cfg.max_object_range]
    return objects_pts, support_pt, is_floor, panels


def _resting_shape(q: np.ndarray, base: float, cfg: PerceptionConfig, max_height: float = 0.35) -> bool:
    """Whether the points ``q`` (lowest at ``base``) look like an object resting on a top the scan does not
    show, not like the upper part of furniture whose lower part is hidden: at least 5 cm across both ways (not a
    leg, a post or a panel's edge), at most ``max_height`` seen, and a top face seen (>= 30 % of the points within
    2 cm of the highest), as any object under a sensor above it shows; a few points are not evidence enough
    (the caller asks for 4 x ``cfg.min_object_points``)."""
    e = _principal_extents(q)
    zmax = float(q[:, 2].max())
    return bool(e[0] >= 0.05 and e[1] <= cfg.max_object_extent and zmax - base <= max_height
                and np.mean(q[:, 2] > zmax - 0.02) >= 0.3 and not _sparse(q, cfg))


def _nothing_below(p: np.ndarray, q: np.ndarray, band: float, base: float, cs: float, share: float = 0.1) -> bool:
    """True when the scan shows nothing under the points ``q`` (whose lowest points are at ``base``): fewer than
    ``share`` of their ``cs`` xy cells hold a point between the floor band and 3 cm under ``base``."""
    return _cells_with_points_between(p, q, band + 0.01, base - 0.03, cs) < share


def _structure_tops(p: np.ndarray, band: float, cfg: PerceptionConfig):
    """Connected structures above the floor band on a 3 cm grid (gaps under 4.5 cm bridged): the top height and
    the xy extent of each, and each point's structure (-1: in the floor band or above ``cfg.max_headroom``)."""
    m = np.flatnonzero((p[:, 2] > band) & (p[:, 2] < cfg.max_headroom))
    lab = -np.ones(len(p), np.int64)
    if len(m) == 0:
        return np.zeros(1), lab
    cen, inv = voxel_downsample(p[m], 0.03)
    cl = _clusters(cen, 0.045)
    k = cl.max() + 1
    top = np.full(k + 1, -np.inf)  # index -1 (no structure) -> -inf, extent 0
    np.maximum.at(top, cl, cen[:, 2])
    lo = np.full((k + 1, 2), np.inf)
    hi = np.full((k + 1, 2), -np.inf)
    for a in range(2):
        np.minimum.at(lo[:, a], cl, cen[:, a])
        np.maximum.at(hi[:, a], cl, cen[:, a])
    ext = np.where(np.isfinite(lo).all(axis=1), (hi - lo).max(axis=1), 0.0)
    lab[m] = cl[inv]
    return top, ext, lab


def perceive(cloud: PointCloud, cfg: PerceptionConfig | None = None) -> tuple[SceneSpec, Segmentation]:
    """Scan -> (``SceneSpec`` in the engine frame, per-point ``Segmentation`` of the input cloud)."""
    import time

    cfg = cfg or PerceptionConfig()
    timings: dict = {}
    t0 = time.perf_counter()
    src = cloud.source or "the cloud"
    pts_in = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    n_in = len(pts_in)
    if n_in == 0:
        raise InputError(f"{src}: the cloud is empty (0 points); give a scan with points")
    valid = np.isfinite(pts_in).all(axis=1)
    if not valid.any():
        raise InputError(f"{src}: all {n_in} points are NaN/inf; give a scan with valid points")
    warnings = list(cloud.warnings)
    c2 = PointCloud(pts_in[valid], None, src, cloud.kind, cloud.units, 1.0, cloud.frame_hint, cloud.viewpoints)
    c2 = to_metres(c2)
    warnings += [w for w in c2.warnings if w not in warnings]
    scale = c2.scale
    pts = pts_in[valid] * scale
    vox, inv = voxel_downsample(pts, cfg.voxel)
    col_v = _voxel_colours(None if cloud.colors is None else np.asarray(cloud.colors, float).reshape(-1, 3)[valid],
                           inv, len(vox))
    if len(vox) < 100:
        raise InputError(f"{src}: only {len(vox)} distinct {cfg.voxel * 100:.0f} cm cells occupied; give a denser "
                         f"scan of a room")
    timings["load_downsample_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    coarse, _ = voxel_downsample(vox, cfg.normal_voxel)
    nrm_c = _normals(coarse, cfg)
    nrm = nrm_c[cKDTree(coarse).query(vox, workers=-1)[1]]
    # depth noise model: sigma = k * range^2 from the nearest known sensor position
    if c2.viewpoints is not None and len(c2.viewpoints):
        vp = np.asarray(c2.viewpoints, float) * scale
        rng_ = np.min(np.linalg.norm(vox[:, None, :] - vp[None, :, :], axis=2), axis=1)
        sigma = cfg.noise_k * rng_ ** 2
    else:
        sigma = np.zeros(len(vox))
    tol = np.clip(1.5 * sigma, cfg.plane_tol, 0.03)
    timings["normals_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    up = _estimate_up(coarse, nrm_c, c2, cfg)
    cos_h = math.cos(math.radians(cfg.horizontal_deg))
    floor_region = None
    floor_visible = True
    for _pass in range(2):
        R = _rotation_to_z(up)
        p = vox @ R.T
        up_mask = np.abs(nrm @ up) > cos_h
        regions = _horizontal_regions(p, up_mask, tol, cfg)
        big = [r for r in regions if r.area >= cfg.min_floor_area]
        if not big and regions:  # nothing floor-sized: fall back on the largest horizontal surface
            big = [max(regions, key=lambda r: r.area)]
        if not big:
            raise InputError(f"{src}: no horizontal surface found (no floor, table or shelf facing up); scan a "
                             f"scene that shows the floor or a support surface")
        floor_region = min(big, key=lambda r: r.z)
        fp = p[floor_region.idx]
        # refine up with a least-squares plane through the floor region (engine frame), then back
        c = fp.mean(axis=0)
        _, _, vt = np.linalg.svd(fp - c, full_matrices=False)
        nz = vt[2] if vt[2][2] > 0 else -vt[2]
        up_new = R.T @ nz
        up_new /= np.linalg.norm(up_new)
        if _pass == 0:
            if float(up_new @ up) > math.cos(math.radians(0.3)):
                break  # the floor fit agrees with the normals: the regions of this pass stand
            up = up_new
    z_floor = floor_region.z
    zt = np.clip(3.0 * sigma, 0.01, 0.06)
    in_floor = np.zeros(len(p), bool)
    in_floor[floor_region.idx] = True
    for _it in range(3):  # re-centre the floor height on all points near it (noise is symmetric)
        m = (np.abs(p[:, 2] - z_floor) < zt) & (up_mask | in_floor)
        z_floor = float(np.median(p[m, 2]))
    below = float(np.mean(p[:, 2] < z_floor - 0.05))
    if floor_region.area < cfg.floor_visible_area or below > 0.03:
        floor_visible = False
        warnings.append(f"{src}: no floor visible; using the lowest large horizontal surface "
                        f"({floor_region.area:.2f} m^2) as the floor, heights are relative to it")
        log.warning(warnings[-1])
    # engine frame: rotate up to z, floor at 0
    t_vec = np.array([0.0, 0.0, z_floor])
    p = p - t_vec
    for r in regions:
        r.z -= z_floor
    timings["gravity_floor_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    supports = [r for r in regions if r is not floor_region and r.extent >= cfg.min_support_extent
                and r.area >= cfg.min_support_area and r.z > cfg.min_support_height]
    supports.sort(key=lambda r: (r.z, -r.area))
    nv = len(p)
    lab_v = np.full(nv, FURNITURE_LABEL, np.int64)
    eyes = None
    if c2.viewpoints is not None and len(c2.viewpoints):
        eyes = (np.asarray(c2.viewpoints, float) * scale) @ R.T - t_vec
    objects_pts, support_pt, is_floor, panels = _segment(p, supports, floor_region, cfg, eyes, col_v)
    lab_v[is_floor] = FLOOR_LABEL
    timings["segment_s"] = time.perf_counter() - t1

    # ---------------------------------------------------------------- completion and the SceneSpec
    t1 = time.perf_counter()
    # engine <- input: p_e = R (s p_in) - t ;  input <- engine: p_in = R^T (p_e + t) / s
    to_input = np.eye(4)
    to_input[:3, :3] = R.T / scale
    to_input[:3, 3] = R.T @ t_vec / scale
    tree_all = cKDTree(p) if eyes is not None and len(eyes) > 1 else None

    surfaces: list[Surface] = [Surface(FLOOR, FLOOR, 0.0, rect_polygon(0, 0, 2 * FLOOR_HALF_EXTENT,
                                                                       2 * FLOOR_HALF_EXTENT, 0.0),
                                       np.zeros(4, bool), (0.0, 0.0, 0.0), cfg.friction, unbounded=True)]
    sup_ids = []
    info_supports = []
    for k, r in enumerate(supports):
        sid = f"support_{k}"
        sup_ids.append(sid)
        poly = _simplify_convex(r.hull, cfg.max_support_vertices)
        cx, cy, _, _, yaw = _min_area_rect(p[r.idx, :2])
        surfaces.append(Surface(sid, "", float(r.z), poly, _edge_blocked(poly, panels[k]), (cx, cy, yaw), None))
        outl = _outline(p[r.idx, :2], cfg.grid)
        o3 = np.concatenate([outl, np.full((len(outl), 1), r.z)], axis=1)
        info_supports.append({"id": sid, "height_above_floor": round(float(r.z), 4),
                              "area_m2": round(float(r.area), 4),
                              "outline": _to_input_list(o3, to_input), "owner": None, "seen": True})

    # furniture: supports that overlap in xy (shelf boards) belong to one piece
    parent = list(range(len(supports)))
    find = partial(_find, parent)

    for i in range(len(supports)):
        for j in range(i + 1, len(supports)):
            a, b = supports[i], supports[j]
            if _inside_convex(a.hull, b.hull, margin=-0.05).any() or _inside_convex(b.hull, a.hull, -0.05).any() \
                    or _inside_convex(a.hull, p[b.idx[:: max(1, len(b.idx) // 200)], :2], 0.0).any():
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

    objects: list[ObjectSpec] = []
    lab_v[support_pt] = FURNITURE_LABEL
    for k, (idx, si) in enumerate(objects_pts):
        q = p[idx]
        if si == UNSEEN_SUPPORT:  # a hidden top at the object's lowest seen points, under its footprint
            sid = f"unseen_{k}"
            z_base = float(np.percentile(q[:, 2], 2))
            cx, cy, sx, sy, yaw = _min_area_rect(q[:, :2])
            poly = rect_polygon(cx, cy, sx + 0.06, sy + 0.06, yaw)
            surfaces.append(Surface(sid, sid, z_base, poly, np.zeros(4, bool), (cx, cy, yaw), None))
            furniture.append(Furniture(sid, "scan", (Solid(sid, "box", (cx, cy, z_base / 2),
                                                           (sx + 0.06, sy + 0.06, z_base), yaw),),
                                       (sid,), poly, ("-y", "+x", "+y", "-x"), z_base))
            info_supports.append({"id": sid, "height_above_floor": round(z_base, 4),
                                  "area_m2": round(_poly_area(poly), 4),
                                  "outline": _to_input_list(np.c_[poly, np.full(4, z_base)], to_input),
                                  "owner": sid, "seen": False})
            warnings.append(f"{src}: object_{k} rests on a surface the scan does not show; assumed at its lowest "
                            f"seen point, {z_base:.2f} m above the floor")
            log.warning(warnings[-1])
        else:
            z_base = 0.0 if si < 0 else supports[si].z
            sid = FLOOR if si < 0 else sup_ids[si]
        noise = cfg.noise_k * float(np.min(np.sum((eyes - q.mean(axis=0)) ** 2, axis=1))) if eyes is not None \
            and len(eyes) else 0.0
        view = _view_direction(q, eyes, tree_all, cfg.noise_k)
        vol, com, foot, top = _complete(q, z_base, view, cfg.column, noise=noise)
        cx, cy, sx, sy, yaw = _min_area_rect(foot)
        hz = top - z_base
        name = f"object_{k}"
        obj = ObjectSpec(name, "box", (sx, sy, hz), (cx, cy, z_base + hz / 2), tuple(map(float, com)), yaw, sid,
                         vol, cfg.density, None, cfg.friction, cfg.cd, "scan")
        # an object at rest has its centre of mass over its support: where the seen outline misses it (the
        # object hides the board's corner or back), the support reaches under it
        reach_under = partial(_reach_under, surfaces, si, panels[si] if si >= 0 else [], foot, cfg=cfg)
        reach_under(com, 0.5 * min(sx, sy))
        ball = _ball(q, z_base, view, noise, np.asarray(surfaces[1 + si].polygon) if si >= 0 else None, cfg)
        if ball is not None:  # the whole sphere, seen side and hidden side: its volume and centre of mass
            bx, by, br = ball
            c = (bx, by, z_base + br)
            obj = ObjectSpec(name, "sphere", (2 * br, 2 * br, 2 * br), c, c, 0.0, sid, 4.0 / 3.0 * math.pi * br ** 3,
                             cfg.density, None, cfg.friction, cfg.ball_cd, "scan")
            reach_under(np.array(c), br)
            log.info("%s: %s is a ball, r %.3f m, centre (%.3f, %.3f, %.3f)", src, name, br, *c)
        objects.append(obj)
        lab_v[idx] = k
    objects, surfaces = _stacks(objects, surfaces, p, objects_pts, lab_v, cfg)
    if not objects and not supports and np.mean(lab_v == FLOOR_LABEL) > 0.95:
        raise InputError(f"{src}: the scan is a single flat plane with nothing on it; scan the furniture and the "
                         f"objects to assess, not only the floor")
    timings["complete_s"] = time.perf_counter() - t1

    # ---------------------------------------------------------------- report fields (input frame)
    up_in = R.T @ np.array([0.0, 0.0, 1.0])
    fpt = _to_input_list(np.array([[0.0, 0.0, 0.0]]), to_input)[0]
    d = -float(np.dot(up_in, fpt))
    info = {
        "up": [round(float(x), 6) for x in up_in],
        "floor": {"visible": floor_visible, "point": fpt, "normal": [round(float(x), 6) for x in up_in],
                  "plane": [round(float(x), 6) for x in (*up_in, d)], "area_m2": round(float(floor_region.area), 3),
                  "warning": None if floor_visible else warnings[-1]},
        "supports": info_supports,
        "units": c2.units, "scale_to_metres": scale, "warnings": warnings,
        "points": {"input": int(n_in), "valid": int(valid.sum()), "downsampled": int(nv)},
    }
    spec = SceneSpec(name=_stem(src), surfaces=surfaces, furniture=furniture, objects=objects, room_size=None,
                     floor_friction=cfg.friction, to_input_frame=to_input, info=info, source=src)

    labels = np.full(n_in, INVALID_LABEL, np.int32)
    labels[valid] = lab_v[inv]
    eng = np.full((n_in, 3), np.nan, np.float32)
    eng[valid] = (pts @ R.T - t_vec).astype(np.float32)
    timings["total_s"] = time.perf_counter() - t0
    seg = Segmentation(labels, [o.name for o in objects], eng, timings, warnings)
    return spec, seg


def _stacks(objects, surfaces, p, objects_pts, lab_v, cfg):
    """Object-on-object: an object whose base sits on another object's top (and over it) is re-based there.

    A cluster resting on a support whose lower part (below an upward-facing layer) is wider than its upper part
    is split at that layer into two objects. Here only the re-basing of separate clusters is done; the
    returned surfaces gain the lower object's top face (``on_object=True``, id = its name).
    """
    out = list(objects)
    extra = []
    for i, o in enumerate(objects):
        base = o.center[2] - o.size[2] / 2
        for j, b in enumerate(objects):
            if i == j or b.support != o.support or b.shape == "sphere":  # a ball has no top face to hold things
                continue
            btop = b.center[2] + b.size[2] / 2
            if abs(base - btop) < 0.03 and base > b.center[2]:
                poly = rect_polygon(b.center[0], b.center[1], b.size[0], b.size[1], b.yaw)
                if _inside_convex(poly, np.array([o.com[:2]]), 0.0).all():
                    out[i] = _replace(o, support=b.name)
                    if not any(s.id == b.name for s in surfaces + extra):
                        extra.append(Surface(b.name, b.name, float(btop), poly, np.zeros(4, bool),
                                             (b.center[0], b.center[1], b.yaw), b.friction, on_object=True))
                    break
    return out, surfaces + extra


def _replace(o, **kw):
    from dataclasses import replace

    return replace(o, **kw)


def _replace_owner(s: Surface, owner: str) -> Surface:
    return _replace(s, owner=owner)


def _to_input_list(pe: np.ndarray, to_input: np.ndarray) -> list:
    h = np.concatenate([pe, np.ones((len(pe), 1))], axis=1) @ to_input.T
    return [[round(float(v), 5) for v in row[:3]] for row in h]


def _stem(src: str) -> str:
    from pathlib import Path

    return Path(src).stem or "scan"

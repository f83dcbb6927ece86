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
   over those columns.

The engine frame: metres, z up, floor at z = 0; ``SceneSpec.to_input_frame`` maps it back to the input frame.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import InputError
from .io import PointCloud, to_metres
from .spec import (FLOOR, FLOOR_HALF_EXTENT, Furniture, ObjectSpec, SceneSpec, Solid, Surface, convex_hull,
                   polygon_area, rect_polygon)

log = logging.getLogger(__name__)

FURNITURE_LABEL = -1
FLOOR_LABEL = -2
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
    min_support_area: float = 0.05  # m^2
    min_support_extent: float = 0.25  # m, longest side of a support's box
    min_floor_area: float = 0.3  # m^2
    floor_visible_area: float = 1.5  # m^2: a smaller lowest surface triggers the "no floor visible" warning
    cluster_radius: float = 0.022  # m, Euclidean clustering
    min_object_points: int = 10  # downsampled points
    object_clearance: float = 0.004  # m above the support band
    max_object_extent: float = 0.65  # m, a larger cluster is furniture
    max_floor_object_height: float = 0.65  # m
    column: float = 0.005  # m, completion column size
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


def _regions(xy: np.ndarray, grid: float):
    """Connected xy regions (8-connected cells of a ``grid`` raster). Returns labels [N] and cell keys."""
    from scipy import ndimage

    q = np.floor(xy / grid).astype(np.int64)
    q0 = q.min(axis=0)
    q -= q0
    shape = tuple(q.max(axis=0) + 1)
    img = np.zeros(shape, bool)
    img[q[:, 0], q[:, 1]] = True
    lab, nlab = ndimage.label(img, structure=np.ones((3, 3)))
    return lab[q[:, 0], q[:, 1]] - 1, nlab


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


def _horizontal_regions(p: np.ndarray, up_mask: np.ndarray, tol: np.ndarray, cfg: PerceptionConfig) -> list[_Region]:
    """Large flat upward-facing regions (engine frame ``p``)."""
    z = p[:, 2]
    cand = np.flatnonzero(up_mask)
    if len(cand) == 0:
        return []
    zc = z[cand]
    bins = np.arange(zc.min() - 0.01, zc.max() + 0.015, 0.005)
    min_pts = cfg.min_support_area / cfg.voxel ** 2 * 0.3
    out: list[_Region] = []
    cell_area = cfg.grid ** 2
    for _ in range(40):
        if len(cand) < min_pts:
            break
        hist, edges = np.histogram(zc, bins=bins)
        if hist.max() < min_pts:
            break
        k = int(np.argmax(hist))
        z0 = 0.5 * (edges[k] + edges[k + 1])
        band = np.abs(zc - z0) < np.maximum(tol[cand], 0.5 * (edges[1] - edges[0]) + 1e-4)
        for _it in range(3):
            z0 = float(np.median(zc[band]))
            band = np.abs(zc - z0) < tol[cand]
        band |= np.abs(zc - 0.5 * (edges[k] + edges[k + 1])) < 0.0026
        sel = cand[band]
        cand, zc = cand[~band], zc[~band]
        if len(sel) < min_pts:
            continue
        lab, nlab = _regions(p[sel, :2], cfg.grid)
        cells = np.floor(p[sel, :2] / cfg.grid).astype(np.int64)
        for r in range(nlab):
            ri = sel[lab == r]
            if len(ri) < 10:
                continue
            ncell = len(np.unique(cells[lab == r], axis=0))
            area = ncell * cell_area
            if area < cfg.min_support_area:
                continue
            try:
                hull = _hull(p[ri, :2])
            except InputError:
                continue
            _, _, sx, sy, _ = _min_area_rect(p[ri, :2])
            out.append(_Region(float(np.median(z[ri])), ri, area, hull, max(sx, sy)))
    return out


def _overlap(r, p, cells: set, grid: float) -> float:
    """Share of region ``r``'s grid cells that the floor also occupies (then ``r`` is floor noise)."""
    own = set(map(tuple, np.floor(p[r.idx, :2] / grid).astype(np.int64).tolist()))
    return len(own & cells) / max(len(own), 1)


def _complete(p_obj: np.ndarray, z_base: float, view_xy: np.ndarray | None, col: float):
    """Fill an object's footprint in columns from ``z_base`` to its observed top.

    Returns (volume m^3, com [3], footprint xy points [M, 2], top z).
    """
    xy = p_obj[:, :2]
    foot = xy
    if view_xy is not None:
        # one sensor: the far side is hidden; extrude the seen footprint away from the sensor until it is as
        # deep as it is wide (round/boxy objects)
        c = xy.mean(axis=0)
        d = c - view_xy
        nd = np.linalg.norm(d)
        if nd > 1e-6:
            d /= nd
            perp = np.array([-d[1], d[0]])
            depth = np.ptp(xy @ d)
            width = np.ptp(xy @ perp)
            if depth < 0.9 * width:
                steps = np.linspace(0.0, width - depth, 6)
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
    # observed tops per column
    q = np.floor((xy - lo) / col).astype(np.int64)
    key = q[:, 0] * len(gy) + q[:, 1]
    tops = np.full(len(cells), -np.inf)
    np.maximum.at(tops, np.clip(key, 0, len(cells) - 1), p_obj[:, 2])
    seen = np.isfinite(tops)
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
        if _pass == 0:
            up = up_new / np.linalg.norm(up_new)
    z_floor = floor_region.z
    zt = np.clip(3.0 * sigma, 0.01, 0.06)
    in_floor = np.zeros(len(p), bool)
    in_floor[floor_region.idx] = True
    for _it in range(3):  # re-centre the floor height on all points near it (noise is symmetric)
        m = (np.abs(p[:, 2] - z_floor) < zt) & (up_mask | in_floor)
        z_floor = float(np.median(p[m, 2]))
    floor_cells = set(map(tuple, np.floor(p[floor_region.idx, :2] / cfg.grid).astype(np.int64).tolist()))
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
    zf_tol = np.clip(3.0 * sigma, 0.01, 0.08)
    supports = [r for r in regions if r is not floor_region and r.extent >= cfg.min_support_extent
                and r.z > max(0.025, float(np.median(zf_tol[r.idx])) + 0.01)
                and not (r.z < 0.1 and _overlap(r, p, floor_cells, cfg.grid) > 0.3)]
    supports.sort(key=lambda r: (r.z, -r.area))
    nv = len(p)
    lab_v = np.full(nv, FURNITURE_LABEL, np.int64)
    zf_tol = np.clip(3.0 * sigma, 0.01, 0.08)
    is_floor = p[:, 2] < zf_tol
    lab_v[is_floor] = FLOOR_LABEL
    support_pt = np.zeros(nv, bool)
    for r in supports:
        near = np.abs(p[:, 2] - r.z) < tol
        near &= _inside_convex(r.hull, p[:, :2], margin=-0.01) if near.any() else near
        support_pt |= near
    rest = np.flatnonzero(~is_floor & ~support_pt)
    comp = _clusters(p[rest], cfg.cluster_radius)

    # headroom of each support: the next support above it that overlaps it in xy
    head = []
    for i, r in enumerate(supports):
        hz = 2.5
        for s in supports[i + 1:]:
            if s.z > r.z + 0.05 and _inside_convex(s.hull, r.hull, margin=-0.02).any() | \
                    _inside_convex(r.hull, s.hull, margin=-0.02).any():
                hz = min(hz, s.z - r.z - 0.03)
        head.append(hz)

    objects_pts: list[tuple[np.ndarray, int]] = []  # (indices into vox, support index or -1 = floor)
    order = np.argsort(comp, kind="stable")
    splits = np.flatnonzero(np.diff(comp[order])) + 1
    for members in np.split(order, splits):
        idx = rest[members]
        if len(idx) < cfg.min_object_points:
            continue
        q = p[idx]
        zmin, zmax = q[:, 2].min(), q[:, 2].max()
        low = q[q[:, 2] < zmin + 0.03, :2]
        ext_xy = np.ptp(q[:, :2], axis=0).max()
        thin_panel = np.sort(np.ptp(q[:, :2], axis=0))[0] < 0.08 and ext_xy > 0.35 and zmax - zmin > 0.25
        rest_on = -2
        for si in range(len(supports) - 1, -1, -1):
            r = supports[si]
            if r.z - 0.03 <= zmin <= r.z + 0.06 and _inside_convex(r.hull, low, margin=-0.02).mean() > 0.5:
                rest_on = si
                break
        if rest_on == -2 and zmin < zf_tol[idx].max() + 0.03 and zmax > zf_tol[idx].max() + 0.015:
            under = any(_inside_convex(r.hull, q[:, :2], margin=-0.02).mean() > 0.3 and zmax > r.z - 0.08
                        for r in supports)
            if not under:
                rest_on = -1
        small = ext_xy <= cfg.max_object_extent and not thin_panel
        base_z = supports[rest_on].z if rest_on >= 0 else 0.0
        if rest_on >= -1 and zmax - base_z < max(0.012, 3.0 * float(np.median(sigma[idx]))):
            rest_on = -3  # sensor noise above a surface, not an object
        if rest_on >= 0 and small and zmax - zmin <= head[rest_on] + 0.05:
            objects_pts.append((idx, rest_on))
            continue
        if rest_on == -1:
            flat = np.mean(np.abs(nrm[idx] @ up) > 0.8) > 0.7
            if flat and q[:, 2].mean() < 2.5 * np.median(sigma[idx]) + 0.01:
                rest_on = -3  # a noisy patch of floor, not an object
        if rest_on == -1 and small and zmax - zmin <= cfg.max_floor_object_height:
            objects_pts.append((idx, -1))
            continue
        # furniture (or a wall): cut out what stands on a support inside its outline
        taken = np.zeros(len(idx), bool)
        for si, r in enumerate(supports):
            m = (q[:, 2] > r.z + cfg.plane_tol) & (q[:, 2] < r.z + head[si]) & ~taken
            if not m.any():
                continue
            m[m] = _inside_convex(r.hull, q[m, :2], margin=0.015)
            if m.sum() < cfg.min_object_points:
                continue
            sub = np.flatnonzero(m)
            sl = _clusters(q[sub], cfg.cluster_radius)
            for k in np.unique(sl):
                kk = sub[sl == k]
                if len(kk) < cfg.min_object_points:
                    continue
                qk = q[kk]
                e = np.ptp(qk[:, :2], axis=0)
                if qk[:, 2].min() > r.z + 0.06 or e.max() > cfg.max_object_extent:
                    continue
                if np.sort(e)[0] < 0.08 and e.max() > 0.35 and np.ptp(qk[:, 2]) > 0.25:
                    continue
                taken[kk] = True
                objects_pts.append((idx[kk], si))
    timings["segment_s"] = time.perf_counter() - t1

    # ---------------------------------------------------------------- completion and the SceneSpec
    t1 = time.perf_counter()
    # engine <- input: p_e = R (s p_in) - t ;  input <- engine: p_in = R^T (p_e + t) / s
    to_input = np.eye(4)
    to_input[:3, :3] = R.T / scale
    to_input[:3, 3] = R.T @ t_vec / scale
    views = None
    if c2.viewpoints is not None and len(c2.viewpoints) == 1:
        views = ((R @ (c2.viewpoints[0] * scale)) - t_vec)[:2]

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
        surfaces.append(Surface(sid, "", float(r.z), poly, np.zeros(len(poly), bool), (cx, cy, yaw), None))
        outl = _outline(p[r.idx, :2], cfg.grid)
        o3 = np.concatenate([outl, np.full((len(outl), 1), r.z)], axis=1)
        info_supports.append({"id": sid, "height_above_floor": round(float(r.z), 4),
                              "area_m2": round(float(r.area), 4),
                              "outline": _to_input_list(o3, to_input), "owner": None})

    # furniture: supports that overlap in xy (shelf boards) belong to one piece
    parent = list(range(len(supports)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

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
        z_base = 0.0 if si < 0 else supports[si].z
        sid = FLOOR if si < 0 else sup_ids[si]
        q = p[idx]
        vol, com, foot, top = _complete(q, z_base, views, cfg.column)
        cx, cy, sx, sy, yaw = _min_area_rect(foot)
        hz = top - z_base
        name = f"object_{k}"
        objects.append(ObjectSpec(name, "box", (sx, sy, hz), (cx, cy, z_base + hz / 2), tuple(map(float, com)),
                                  yaw, sid, vol, cfg.density, None, cfg.friction, cfg.cd, "scan"))
        lab_v[idx] = k
    objects, surfaces = _stacks(objects, surfaces, p, objects_pts, lab_v, cfg)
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
            if i == j or b.support != o.support:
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

"""Geometry helpers shared by the perception stages: hulls, rectangles, polygons, clustering, cells."""
from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import boundary_distance
from fallrisk_jax.scene.spec import Surface


def depth_noise(q: np.ndarray, eyes: np.ndarray | None, noise_k: float) -> float:
    """The depth-noise sigma (m) at the points ``q`` [N, 3]: ``noise_k x range^2`` from the nearest known
    sensor (``eyes`` [E, 3]) to their mean; 0 when no sensor is known."""
    if eyes is None or not len(eyes):
        return 0.0
    return noise_k * float(np.min(np.sum((eyes - q.mean(axis=0)) ** 2, axis=1)))


def sight_blocked(eye: np.ndarray, targets: np.ndarray, tree: cKDTree, stop, start: float, step: float,
                  radius: float) -> np.ndarray:
    """[M] bool: the sight line from ``eye`` [3] to each of ``targets`` [M, 3] passes a point of ``tree``
    within ``radius`` (m), marched from ``start`` m from the eye to ``stop`` (m, scalar or [M]) short of the
    target in steps of ``step`` m. The one sight-line test of perception (complete._view_direction: did a
    sensor see an object; occlusion.shadowed: is a gap hidden from every sensor)."""
    v = targets - eye
    L = np.linalg.norm(v, axis=1)
    end = L - np.broadcast_to(np.asarray(stop, float), L.shape)
    hit = np.zeros(len(targets), bool)
    for t in np.arange(start, float(end.max(initial=start)), step):
        live = ~hit & (t < end)
        if not live.any():
            continue
        d, _ = tree.query(eye + (t / L[live])[:, None] * v[live], distance_upper_bound=radius)
        hit[np.flatnonzero(live)[np.isfinite(d)]] = True
    return hit


def _find(parent, x):
    """Union-find root of ``x`` in the forest ``parent`` (list or int array, edited in place: path
    halving)."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def _hull(xy: np.ndarray) -> np.ndarray:
    """Convex hull [P, 2] CCW of [N, 2] points (scipy/Qhull); ``InputError`` when degenerate.

    Not ``geom2d.convex_hull``: the same polygon, but from another start vertex, and ``_min_area_rect`` keeps
    the first of equally small rectangles (a box's two equal-area edges give (sx, sy, yaw) or (sy, sx,
    yaw -+ pi/2)), so the scanned objects' sizes and yaws, and every support's vertex order, would change.
    """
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


def _cell_stats(xy: np.ndarray, z: np.ndarray, cs: float):
    """Per occupied ``cs`` cell: keys [C, 2], point->cell index [N], count, median z, 90th-percentile z."""
    q = np.floor(xy / cs).astype(np.int64)
    keys, inv, cnt = unique_cells(q, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.lexsort((z, inv))
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    zs = z[order]
    med = 0.5 * (zs[start + (cnt - 1) // 2] + zs[start + cnt // 2])
    p90 = zs[start + np.floor(0.9 * (cnt - 1)).astype(np.int64)]
    return keys, inv, cnt, med, p90


def unique_cells(q: np.ndarray, return_inverse: bool = False, return_counts: bool = False):
    """``np.unique(q, axis=0, ...)`` for integer cell indices ``q [N, k]``: the same rows in the same
    (lexicographic) order with the same inverse and counts, through one int64 key per row (a 1-D sort,
    several times faster than the row-wise one); the row-wise ``np.unique`` when the key would overflow."""
    q = np.asarray(q)
    if len(q) == 0 or q.ndim != 2 or not np.issubdtype(q.dtype, np.integer):
        return np.unique(q, axis=0, return_inverse=return_inverse, return_counts=return_counts)
    lo = q.min(axis=0).astype(np.int64)
    span = q.max(axis=0).astype(np.int64) - lo + 1
    if float(np.prod(span.astype(float))) >= 2.0 ** 62:
        return np.unique(q, axis=0, return_inverse=return_inverse, return_counts=return_counts)
    key = np.zeros(len(q), np.int64)
    for j in range(q.shape[1]):  # the first column most significant: the rows' lexicographic order
        key = key * span[j] + (q[:, j].astype(np.int64) - lo[j])
    res = np.unique(key, return_inverse=return_inverse, return_counts=return_counts)
    u = res[0] if isinstance(res, tuple) else res
    rows = np.empty((len(u), q.shape[1]), q.dtype)
    for j in range(q.shape[1] - 1, -1, -1):
        rows[:, j] = u % span[j] + lo[j]
        u = u // span[j]
    if not isinstance(res, tuple):
        return rows
    return (rows, *(r.ravel() for r in res[1:]))


def rows_lookup(q: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``[len(q)]`` index of each integer row of ``q [N, k]`` in ``table [T, k]`` (rows unique), -1 where
    it is absent: a dictionary lookup of cell tuples, in one sort and one binary search."""
    out = np.full(len(q), -1, np.int64)
    if len(q) == 0 or len(table) == 0:
        return out
    q, table = np.asarray(q, np.int64), np.asarray(table, np.int64)
    both = np.concatenate([q, table])
    lo = both.min(axis=0)
    span = both.max(axis=0) - lo + 1
    if float(np.prod(span.astype(float))) >= 2.0 ** 62:  # no single key: a dictionary
        at = {tuple(r): i for i, r in enumerate(table.tolist())}
        return np.fromiter((at.get(tuple(r), -1) for r in q.tolist()), np.int64, len(q))
    key = np.zeros(len(both), np.int64)
    for j in range(both.shape[1]):
        key = key * span[j] + (both[:, j] - lo[j])
    kq, kt = key[:len(q)], key[len(q):]
    order = np.argsort(kt, kind="stable")
    pos = np.minimum(np.searchsorted(kt[order], kq), len(kt) - 1)
    hit = kt[order][pos] == kq
    out[hit] = order[pos[hit]]
    return out


def _edge_hugging(q: np.ndarray, hull: np.ndarray, d_max: float = 0.03) -> float:
    """Share of the points ``q`` within ``d_max`` of the support outline ``hull`` (either side)."""
    return float(np.mean(boundary_distance(hull, q) < d_max))


def _principal_extents(q: np.ndarray) -> np.ndarray:
    """[2] sorted horizontal extents of the points ``q`` along their principal axes (axis-aligned below 3)."""
    xy = q[:, :2] - q[:, :2].mean(axis=0)
    if len(q) < 3:
        return np.sort(np.ptp(q[:, :2], axis=0))
    _, vec = np.linalg.eigh(np.cov(xy.T))
    return np.sort(np.ptp(xy @ vec, axis=0))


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

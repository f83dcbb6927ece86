"""Small pure-numpy helpers for 2-D convex polygons (host side; world xy, metres).

Conventions: a polygon is ``[P, 2]``, counter-clockwise, no repeated vertex; edge ``i`` runs from vertex ``i``
to ``i + 1``. For a convex CCW polygon the interior is the intersection of the half-planes ``n_i . x <= b_i``
(``halfplanes``: outward unit normals), so ``b_i - n_i . x`` (``edge_distances``) is the signed distance of
``x`` to edge ``i``'s line, positive inside; its minimum over the edges is the exact distance to the boundary
for a point inside (and a lower bound on it, negated, for a point outside).
"""
from __future__ import annotations

import math

import numpy as np

CIRCLE_SIDES = 24  # vertices of the polygon that stands for a disc


def rect_polygon(cx: float, cy: float, sx: float, sy: float, yaw: float) -> np.ndarray:
    """Corners ``[4, 2]`` (CCW) of an ``sx x sy`` rectangle centred at (cx, cy), turned by ``yaw`` rad.

    Edge order: -y side, +x side, +y side, -x side (in the rectangle's own frame).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def circle_polygon(cx: float, cy: float, r: float, n: int = CIRCLE_SIDES) -> np.ndarray:
    """``[n, 2]`` regular CCW polygon inscribed in the circle of radius ``r`` at (cx, cy), vertex 0 on +x."""
    t = np.arange(n) * 2 * np.pi / n
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def convex_hull(points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Convex hull ``[P, 2]`` (CCW, no repeated vertex, collinear points dropped) of ``[N, 2]`` points
    (Andrew's monotone chain), starting at the lowest-x (then lowest-y) point.

    Degenerate input gives fewer than 3 vertices (the distinct points, or the two ends of a segment): callers
    that need an area check ``len(hull) >= 3``.
    """
    pts = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)  # sorted by x, then y
    if len(pts) < 3:
        return pts

    def chain(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= tol:
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _next(a: np.ndarray) -> np.ndarray:
    """``np.roll(a, -1, axis=0)`` (each vertex's successor), without ``np.roll``'s overhead: ten times
    faster on a polygon's few vertices, where scene parsing and reports call it thousands of times."""
    return np.concatenate([a[1:], a[:1]])


def signed_area(poly: np.ndarray) -> float:
    """Shoelace area, positive for a counter-clockwise polygon."""
    x, y = poly[:, 0], poly[:, 1]
    return float(0.5 * (np.dot(x, _next(y)) - np.dot(y, _next(x))))


def polygon_area(poly: np.ndarray) -> float:
    """Area of a simple polygon (either orientation)."""
    return abs(signed_area(poly))


def halfplanes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(n [P, 2], b [P])``: outward unit normals and offsets of a CCW convex polygon, inside =
    ``n . x <= b``."""
    v = np.asarray(poly, float)
    e = _next(v) - v
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, v)


def edge_distances(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``[M, P]`` signed distance of each point ``pts [M, 2]`` to each edge's line, positive inside."""
    n, b = halfplanes(poly)
    return b[None, :] - np.atleast_2d(np.asarray(pts, float)) @ n.T


def inside_convex(poly: np.ndarray, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``[M]`` bool: points at least ``margin`` inside every edge of the CCW convex polygon (the polygon
    shrunk by ``margin``; a negative margin grows it). Points on the boundary count as inside at
    ``margin = 0``."""
    return np.all(edge_distances(poly, pts) >= margin, axis=1)


def boundary_distance(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``[M]`` unsigned distance of each point ``pts [M, 2]`` to the closed polygon's edges (segments)."""
    a = np.asarray(poly, float)
    e = _next(a) - a
    l2 = np.maximum((e ** 2).sum(axis=1), 1e-24)
    x = np.atleast_2d(np.asarray(pts, float))[:, None, :2]
    t = np.clip(((x - a[None]) * e[None]).sum(axis=2) / l2[None], 0.0, 1.0)
    return np.linalg.norm(x - (a[None] + t[..., None] * e[None]), axis=2).min(axis=1)

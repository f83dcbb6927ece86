"""geom2d against independent references: scipy's Qhull, ray casting, dense edge sampling, closed forms."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from fallrisk_jax import geom2d as G

coords = st.integers(-50, 50).map(lambda v: v / 10.0)  # a 0.1 lattice: many collinear and repeated points
point_sets = st.lists(st.tuples(coords, coords), min_size=3, max_size=40).map(np.array)


def _ray_cast(poly, p):
    """Even-odd point in polygon (strictly inside or outside: callers keep away from the boundary)."""
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > p[1]) != (y2 > p[1]):
            x = x1 + (p[1] - y1) * (x2 - x1) / (y2 - y1)
            if x > p[0]:
                inside = not inside
    return inside


def _qhull(pts):
    try:
        return ConvexHull(pts)
    except Exception:  # noqa: BLE001 - Qhull refuses degenerate sets
        return None


@settings(max_examples=200, deadline=None)
@given(point_sets)
def test_convex_hull_matches_qhull(pts):
    hull = G.convex_hull(pts)
    ref = _qhull(pts)
    if ref is None:  # all points on a line (or fewer than 3 distinct)
        assert len(hull) < 3
        return
    assert {tuple(v) for v in hull} == {tuple(v) for v in pts[ref.vertices]}
    assert G.signed_area(hull) == pytest.approx(ref.volume, rel=1e-12)  # CCW: positive
    # strictly convex: every turn is to the left
    for i in range(len(hull)):
        assert G._cross(hull[i - 1], hull[i], hull[(i + 1) % len(hull)]) > 0
    # every input point is inside (or on) the hull
    assert G.inside_convex(hull, pts, margin=-1e-9).all()


def test_convex_hull_degenerate_and_order():
    assert len(G.convex_hull([[0, 0], [1, 1], [2, 2], [3, 3]])) == 2  # a segment: its two ends
    assert len(G.convex_hull([[1, 1], [1, 1], [1, 1]])) == 1
    sq = G.convex_hull([[1, 1], [0, 0], [1, 0], [0, 1], [0.5, 0.5], [0.5, 0]])
    np.testing.assert_array_equal(sq, [[0, 0], [1, 0], [1, 1], [0, 1]])  # from the lowest x, then y; CCW


@settings(max_examples=100, deadline=None)
@given(point_sets, st.integers(0, 2 ** 31 - 1))
def test_inside_and_edge_distances_match_brute_force(pts, seed):
    hull = G.convex_hull(pts)
    if len(hull) < 3:
        return
    rng = np.random.default_rng(seed)
    lo, hi = hull.min(0) - 1, hull.max(0) + 1
    q = rng.uniform(lo, hi, (200, 2))
    bd = G.boundary_distance(hull, q)
    q = q[bd > 1e-6]  # ray casting is exact only away from the boundary
    bd = bd[bd > 1e-6]
    inside = G.inside_convex(hull, q)
    np.testing.assert_array_equal(inside, [_ray_cast(hull, p) for p in q])
    # inside a convex polygon the nearest edge line is the nearest boundary point's edge
    d = G.edge_distances(hull, q).min(axis=1)
    np.testing.assert_allclose(d[inside], bd[inside], atol=1e-9)
    assert (d[~inside] < 0).all() and (-d[~inside] <= bd[~inside] + 1e-9).all()  # outside: a lower bound
    # margin: shrinking by m keeps exactly the points at least m from the boundary
    m = 0.3
    np.testing.assert_array_equal(G.inside_convex(hull, q, margin=m), inside & (bd >= m))


def test_boundary_distance_dense_sampling():
    rng = np.random.default_rng(0)
    poly = G.rect_polygon(0.3, -0.2, 1.2, 0.5, 0.7)
    t = np.linspace(0, 1, 20001)[:, None]
    dense = np.concatenate([a + t * (b - a) for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True)])
    q = rng.uniform(-2, 2, (300, 2))
    ref = np.linalg.norm(q[:, None] - dense[None], axis=2).min(axis=1)
    np.testing.assert_allclose(G.boundary_distance(poly, q), ref, atol=1e-4)


def test_rect_and_circle_polygons():
    cx, cy, sx, sy, yaw = 0.4, -1.0, 2.0, 0.6, math.radians(30)
    r = G.rect_polygon(cx, cy, sx, sy, yaw)
    assert G.signed_area(r) == pytest.approx(sx * sy)  # CCW
    ux, uy = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    mids = 0.5 * (r + np.roll(r, -1, axis=0))
    c = np.array([cx, cy])
    np.testing.assert_allclose(mids, [c - sy / 2 * uy, c + sx / 2 * ux, c + sy / 2 * uy, c - sx / 2 * ux])
    n, b = G.halfplanes(r)
    # outward unit normals, edge order -y +x +y -x
    np.testing.assert_allclose(n, [-uy, ux, uy, -ux], atol=1e-12)
    np.testing.assert_allclose(b - n @ c, [sy / 2, sx / 2, sy / 2, sx / 2])
    for k in (3, 8, 24):
        p = G.circle_polygon(1.0, 2.0, 0.5, k)
        assert G.polygon_area(p) == pytest.approx(0.5 * k * 0.25 * math.sin(2 * math.pi / k))
        np.testing.assert_allclose(np.hypot(p[:, 0] - 1.0, p[:, 1] - 2.0), 0.5)
        assert G.signed_area(p) > 0 and G.polygon_area(p[::-1]) == pytest.approx(G.polygon_area(p))

"""Coverage: ``seen_fraction`` (share of an object's completed surface within seen_radius of its points)
against closed forms, and ``n_points`` / ``seen_fraction`` of perceived objects seen all round or from one
side."""
import math

import numpy as np
import pytest

from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.coverage import seen_fraction, surface_samples
from fallrisk_jax.perception.io import PointCloud
from tests.test_perception import _ball_box_cylinder_on_a_table, _box_surface, _synthetic


def _face_points(c, s, faces, step=0.002):
    """Dense points on the named faces ("top", "-y", "+y", "-x", "+x") of an axis-aligned box."""
    pts = _box_surface(c, s, step)
    rel = (pts - np.asarray(c)) / (np.asarray(s) / 2)
    keep = np.zeros(len(pts), bool)
    for f in faces:
        ax, sign = {"top": (2, 1), "-y": (1, -1), "+y": (1, 1), "-x": (0, -1), "+x": (0, 1)}[f]
        keep |= np.isclose(rel[:, ax], sign, atol=1e-9)
    return pts[keep]


def test_surface_samples_cover_the_exposed_area():
    """The weights sum to the exposed area: a box's top and four sides (no bottom), a sphere's 4 pi r^2."""
    _, w = surface_samples("box", (0.3, 0.2, 0.1), (0, 0, 0.05), 0.7, 0.01)
    assert w.sum() == pytest.approx(0.3 * 0.2 + 2 * 0.1 * (0.3 + 0.2))
    pts, w = surface_samples("sphere", (0.4, 0.4, 0.4), (1, 2, 0.2), 0.0, 0.01)
    assert w.sum() == pytest.approx(4 * math.pi * 0.04)
    np.testing.assert_allclose(np.linalg.norm(pts - [1, 2, 0.2], axis=1), 0.2)
    assert abs(pts[:, 2].mean() - 0.2) < 1e-3  # equal-area lattice: as much above the centre as below


def test_box_seen_fraction_closed_forms():
    """A 0.2 m cube (exposed area 5 x 0.04 m^2): all five faces seen -> 1; the top only -> 1/5 plus the strips
    of width r it covers on the four sides; top and front -> 2/5 plus their strips (top: back, left, right;
    front: left and right; the two r x r corners counted once). r = 1 cm."""
    c, s, r = (0.0, 0.0, 0.1), (0.2, 0.2, 0.2), 0.01
    args = ("box", s, c, 0.0)
    every = _face_points(c, s, ["top", "-y", "+y", "-x", "+x"])
    assert seen_fraction(*args, every, r, 0.004) == pytest.approx(1.0)
    top = (0.04 + 4 * 0.2 * r) / 0.2
    assert seen_fraction(*args, _face_points(c, s, ["top"]), r, 0.004) == pytest.approx(top, abs=0.01)
    front = (0.08 + 3 * 0.2 * r + 2 * 0.2 * r - 2 * r * r) / 0.2
    assert seen_fraction(*args, _face_points(c, s, ["top", "-y"]), r, 0.004) == pytest.approx(front, abs=0.01)
    # the same box turned by 30 degrees about z, with its points turned with it
    a = math.radians(30.0)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    pts = (_face_points(c, s, ["top", "-y"]) - c) @ rot.T + c
    assert seen_fraction("box", s, c, a, pts, r, 0.004) == pytest.approx(front, abs=0.01)


def test_sphere_seen_fraction_of_a_hemisphere():
    """Points over the upper half of a 0.2 m sphere: half its area, plus the band of width r under the equator
    (2 pi R r of 4 pi R^2: r / 2R)."""
    R, r = 0.2, 0.01
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pts = R * v[v[:, 2] >= 0] + [0.0, 0.0, R]
    got = seen_fraction("sphere", (2 * R,) * 3, (0.0, 0.0, R), 0.0, pts, r, 0.005)
    assert got == pytest.approx(0.5 + r / (2 * R), abs=0.01)
    assert seen_fraction("sphere", (2 * R,) * 3, (0.0, 0.0, R), 0.0, np.zeros((0, 3)), r, 0.005) == 0.0


def test_perceived_objects_seen_all_round_and_from_one_side():
    """The synthetic boxes, sampled on all five exposed faces, are seen all round (>= 0.95), their n_points
    are their own input points (each box's surface points, less at most those in the support's band at its
    foot). Seen from one sensor (front and top), the ball, the box and the cylinder show well under that:
    between a quarter and 0.6."""
    pts, boxes = _synthetic()
    spec, seg = perceive(PointCloud(pts, frame_hint="z_up"))
    assert len(seg.n_points) == len(seg.seen_fraction) == len(spec.objects) == 3
    for c, s in boxes.values():
        inside = np.all(np.abs(pts - np.array(c)) <= np.array(s) / 2 + 1e-6, axis=1)
        height = pts[:, 2] - (c[2] - s[2] / 2)
        own = (inside & (height > 1e-3)).sum()  # not the support's own points under the box
        # the points within the support's noise band (min_object_height) at its foot go to the support
        above_band = (inside & (height > 0.008)).sum()
        i = int(np.argmin([np.linalg.norm(np.array(o.com) - np.array(c)) for o in spec.objects]))
        assert seg.seen_fraction[i] >= 0.95, (c, seg.seen_fraction[i])
        assert above_band <= seg.n_points[i] <= own, (c, seg.n_points[i], above_band, own)
    cloud, *_ = _ball_box_cylinder_on_a_table()
    spec, seg = perceive(cloud)
    assert len(spec.objects) == 3
    for o, f in zip(spec.objects, seg.seen_fraction, strict=True):
        assert 0.25 <= f <= 0.6, (o.name, o.shape, f)

"""Support surfaces their objects hide (perception/covered.py): a chair seat seen only as a strip beside the
book lying on it is still a support, as large as the chair at that height, when the chair's structure stands
on the floor and something rests on it; without the book, or with nothing carrying the strip, there is
none."""
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.io import PointCloud
from tests.test_perception import _box_surface, _plane

SEAT_Z = 0.44
DEV2 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "oracle_dev2"


def _chair(book: bool, legs: bool = True):
    """A chair at (1, 1) on a 3 x 3 m floor: a 0.45 x 0.45 x 0.03 m seat (top at 0.44 m; its side faces seen)
    on four 4 cm legs, whose top the scan shows only as a 0.45 x 0.09 m strip at its back edge (0.04 m^2,
    under ``min_support_area``: the rest is hidden by what lies on it), and a 0.25 x 0.30 x 0.04 m book lying
    on the seat's front part (its top and sides seen)."""
    floor = _plane(-0.5, 2.5, -0.5, 2.5, 0.0)
    strip = _plane(0.775, 1.225, 1.135, 1.225, SEAT_Z, step=0.006)
    side = _box_surface((1.0, 1.0, SEAT_Z - 0.015), (0.45, 0.45, 0.03))
    side = side[np.abs(np.abs(side[:, :2] - 1.0).max(axis=1) - 0.225) < 1e-6]  # its four side faces
    parts = [floor, strip, side]
    if legs:
        parts += [_box_surface((1.0 + sx * 0.2, 1.0 + sy * 0.2, (SEAT_Z - 0.03) / 2),
                               (0.04, 0.04, SEAT_Z - 0.03)) for sx in (-1, 1) for sy in (-1, 1)]
    if book:
        b = _box_surface((1.0, 0.96, SEAT_Z + 0.02), (0.25, 0.30, 0.04))
        parts.append(b[b[:, 2] > SEAT_Z + 1e-3])
    p = np.concatenate(parts)
    return p[p[:, 2] > -1e-3]


def _seat(spec):
    return [s for s in spec.info["supports"] if abs(s["height_above_floor"] - SEAT_Z) < 0.02]


def test_a_seat_hidden_by_the_book_on_it_is_a_support_and_the_book_rests_on_it():
    spec, seg = perceive(PointCloud(_chair(book=True), frame_hint="z_up"))
    seat = _seat(spec)
    assert len(seat) == 1, spec.info["supports"]
    out = np.asarray(seat[0]["outline"])[:, :2]
    # the chair's extent at the seat's height, not the seen strip alone (0.45 x 0.09 m)
    assert np.ptp(out, axis=0).min() > 0.3, np.ptp(out, axis=0)
    books = [o for o in spec.objects if o.support == seat[0]["id"]]
    assert len(books) == 1, [(o.support, np.round(o.com, 2)) for o in spec.objects]
    np.testing.assert_allclose(books[0].com[:2], (1.0, 0.96), atol=0.02)
    assert abs(books[0].size[2] - 0.04) < 0.015
    assert any("mostly hidden by what rests on it" in w for w in seg.warnings), seg.warnings


def test_no_covered_seat_without_what_rests_on_it():
    spec, _ = perceive(PointCloud(_chair(book=False), frame_hint="z_up"))
    assert not _seat(spec), spec.info["supports"]  # a bare strip: nothing says a surface goes on under it


def test_no_covered_seat_without_a_structure_carrying_it():
    spec, _ = perceive(PointCloud(_chair(book=True, legs=False), frame_hint="z_up"))
    assert not _seat(spec), spec.info["supports"]  # nothing under it reaches the floor


@pytest.mark.slow
@pytest.mark.skipif(not (DEV2 / "scans" / "scene_05.ply").exists(), reason="needs ../shared/data/oracle_dev2")
def test_rendered_room_book_on_a_chair_whose_seat_it_hides():
    """oracle_dev2 scene_05: a 0.23 x 0.21 m book on a 0.42 x 0.45 m chair seat at 0.447 m, whose top the
    scans show only as a 0.016 m^2 strip. The book is found on a support at the seat's height, its centre
    within the benchmark's 8 cm of the settled pose's (measured 5.2 cm: its hidden part is completed from
    the seen one), and that support's polygon holds the chair's footprint centre. Before covered.py the book
    was lost with the chair on the floor."""
    import json

    from fallrisk_jax.geom2d import inside_convex
    from fallrisk_jax.perception.geometry import _hull
    from tests.helpers import perceived_nearest

    spec, seg, k, dist, com, true = perceived_nearest(DEV2 / "scans", "scene_05", "book_2")
    raw = json.loads((DEV2 / "scenes" / "scene_05.json").read_text())
    chair = next(f for f in raw["furniture"] if f["type"] == "chair")
    assert dist < 0.08, (com, true)
    sup = next(s for s in spec.info["supports"] if s["id"] == spec.objects[k].support)
    assert abs(sup["height_above_floor"] - chair["seat_height"]) < 0.02, sup
    poly = np.asarray(next(s for s in spec.surfaces if s.id == sup["id"]).polygon, float)  # engine frame
    to_input = np.asarray(spec.to_input_frame)
    poly_in = (np.c_[poly, np.full(len(poly), sup["height_above_floor"]), np.ones(len(poly))] @ to_input.T)
    assert inside_convex(_hull(poly_in[:, :2]), np.asarray(chair["pos"], float)[None], margin=0.0)[0]

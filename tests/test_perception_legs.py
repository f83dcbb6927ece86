"""Furniture from structure: a narrow thing standing on the floor up to a support's height at the support's
seen outline is a leg carrying it (a chair whose seat the scan sees only in part), not an object; things
on the floor that reach no support's height, or stand away from it, are objects."""
import numpy as np

from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.io import PointCloud
from tests.test_perception import _box_surface, _plane


def _seen(box):
    return box[box[:, 2] > 1e-3]


def _room(seat_seen: float):
    """A four-legged chair (seat 0.45 x 0.45 m at 0.44 m; 4 cm legs at its corners) whose seat's top the scan
    shows only within ``seat_seen`` of its centre (the rest hidden), a 0.30 m bottle on the floor 0.5 m away
    and a 0.44 m vase (as tall as the seat) 0.6 m from it."""
    floor = _plane(-0.2, 2.4, -0.2, 2.2, 0.0)
    seat_top = _plane(1.0 - seat_seen, 1.0 + seat_seen, 1.0 - seat_seen, 1.0 + seat_seen, 0.44, step=0.008)
    legs = [_seen(_box_surface((1.0 + sx * 0.2, 1.0 + sy * 0.2, 0.21), (0.04, 0.04, 0.42)))
            for sx in (-1, 1) for sy in (-1, 1)]
    bottle = _seen(_box_surface((1.0, 0.3, 0.15), (0.07, 0.07, 0.30)))
    vase = _seen(_box_surface((1.8, 1.0, 0.22), (0.08, 0.08, 0.44)))
    return np.concatenate([floor, seat_top] + legs + [bottle, vase])


def test_legs_at_a_partly_seen_seat_are_furniture_and_the_floor_objects_are_objects():
    spec, _ = perceive(PointCloud(_room(0.17), frame_hint="z_up"))
    seats = [s for s in spec.info["supports"] if abs(s["height_above_floor"] - 0.44) < 0.02]
    assert len(seats) == 1, spec.info["supports"]
    on_floor = sorted((o for o in spec.objects if o.support == "floor"), key=lambda o: o.com[0])
    assert len(on_floor) == 2, [(np.round(o.com, 2), np.round(o.size, 2)) for o in on_floor]
    np.testing.assert_allclose(on_floor[0].com[:2], (1.0, 0.3), atol=0.02)
    np.testing.assert_allclose(on_floor[1].com[:2], (1.8, 1.0), atol=0.02)
    assert on_floor[1].size[2] > 0.4  # the vase as tall as the seat, but standing away from it

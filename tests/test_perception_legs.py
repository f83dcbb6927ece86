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


def test_structures_of_a_table_and_of_nothing_above_the_floor():
    """``furniture.structures``: a table (top and four legs, points 1 cm apart) is one structure reaching down
    to the floor band and a box standing apart another; ``_structure_tops`` gives each one's top and extent,
    and (no point above the band) the same three arrays, empty, with every point -1."""
    from fallrisk_jax.perception.config import PerceptionConfig
    from fallrisk_jax.perception.furniture import _structure_tops, structures

    cfg = PerceptionConfig()
    g = np.arange(0.0, 1.0, 0.01)
    top = np.stack(np.meshgrid(g, g[:60]), -1).reshape(-1, 2)
    pts = [np.c_[top, np.full(len(top), 0.75)]]
    for x, y in [(0.02, 0.02), (0.97, 0.02), (0.02, 0.57), (0.97, 0.57)]:
        z = np.arange(0.02, 0.75, 0.01)
        pts.append(np.c_[np.full(len(z), x), np.full(len(z), y), z])
    box = np.stack(np.meshgrid(np.arange(2.0, 2.2, 0.01), np.arange(0.0, 0.2, 0.01)), -1).reshape(-1, 2)
    pts.append(np.c_[box, np.full(len(box), 0.3)])
    p = np.concatenate(pts)
    lab, cen, cl = structures(p, 0.01, cfg.max_headroom, cfg)
    n_table = len(p) - len(box)
    assert len(set(lab[:n_table])) == 1 and len(set(lab[n_table:])) == 1 and lab[0] != lab[-1] >= 0
    assert float(cen[cl == lab[0], 2].min()) < 0.05  # the table's structure reaches down to the floor
    t, ext, lab2 = _structure_tops(p, 0.01, cfg)
    np.testing.assert_array_equal(lab2, lab)
    assert abs(t[lab[0]] - 0.75) < cfg.structure_cell and abs(ext[lab[0]] - 1.0) < 2 * cfg.structure_cell
    t, ext, lab = _structure_tops(np.c_[p[:, :2], np.zeros(len(p))], 0.01, cfg)  # all in the floor band
    assert len(t) == len(ext) == 1 and np.all(lab == -1) and t[0] == -np.inf and ext[0] == 0.0

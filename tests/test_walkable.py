import numpy as np
import jax
from scipy import ndimage

from fallrisk_jax.human.walkable import connected_components, erode_disk, sittable_mask, walkable_mask


def _room():
    vs = 0.1
    occ = np.zeros((30, 20, 25), bool)
    occ[:, :, 0] = True                       # floor slab
    occ[10:14, 5:9, 1:8] = True               # a table, 0.7 m high
    occ[20:24, 12:16, 21:24] = True           # a shelf hanging at 2.0-2.3 m: walk under it
    occ[2:4, 2:4, 15:17] = True               # a lamp at 1.4-1.6 m: blocks
    occ[25, 2, 1] = True                      # 1 cm-class clutter in the clearance layer: ignored? (0.1 m voxel)
    return occ, vs


def test_walkable_mask_matches_scipy_reference():
    occ, vs = _room()
    w = np.asarray(jax.jit(lambda o: walkable_mask(o, vs, 1, 1.8, 0.2, floor_clearance=0.0))(occ))
    free = ~occ[:, :, 1:19].any(2)
    yy, xx = np.mgrid[-2:3, -2:3]
    disk = xx ** 2 + yy ** 2 <= 4
    ref = ndimage.binary_erosion(free, structure=disk, border_value=0)
    np.testing.assert_array_equal(w, ref)
    assert w[22, 14] and not w[11, 6] and not w[3, 3]
    assert not w[0, 10]                            # at the wall a body does not fit
    # clutter in the lowest layer is ignored with a clearance of one layer
    w2 = np.asarray(walkable_mask(occ, vs, 1, 1.8, 0.0, floor_clearance=0.1))
    assert w2[25, 2] and not np.asarray(walkable_mask(occ, vs, 1, 1.8, 0.0, floor_clearance=0.0))[25, 2]


def test_erosion_radius_zero_and_float_occupancy():
    m = np.random.default_rng(0).random((9, 7)) > 0.3
    np.testing.assert_array_equal(np.asarray(erode_disk(m, 0.0)), m)
    occ, vs = _room()
    np.testing.assert_array_equal(np.asarray(walkable_mask(occ.astype(np.float32), vs, 1)),
                                  np.asarray(walkable_mask(occ, vs, 1)))


def test_connected_components_split_area():
    m = np.ones((10, 10), bool)
    m[:, 4] = False
    m[5, 4] = True                                  # doorway: one part
    lab, n = connected_components(m)
    assert n == 1
    m[5, 4] = False
    m[0:3, 7] = False
    m[2, 5:7] = False                               # closes a 3x2 pocket diagonally only -> separate part
    lab, n = connected_components(m)
    ref, nref = ndimage.label(m)                    # 4-connectivity
    assert n == nref == 3
    sizes = [np.sum(lab == i) for i in range(1, n + 1)]
    assert sizes == sorted(sizes, reverse=True) and np.all((lab > 0) == m)


def test_sittable_cells_next_to_seat():
    walk = np.ones((12, 12), bool)
    seat = np.zeros((12, 12), bool)
    seat[5:7, 5:7] = True
    walk[seat] = False
    s = np.asarray(sittable_mask(seat[None], walk, 0.1, reach=0.15))
    assert s[4, 5] and s[7, 6] and not s[5, 5] and not s[0, 0]
    assert np.all(s <= walk)

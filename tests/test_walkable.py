import jax
import numpy as np
from scipy import ndimage

from fallrisk_jax.human.walkable import erode_disk, free_columns


def walkable_mask(occ, vs, floor_index, person_height=1.8, body_radius=0.2, floor_clearance=0.05):
    """Free columns eroded by the body radius, outside the grid blocked (walkable_grid's two steps)."""
    free = free_columns(occ, vs, floor_index, person_height, floor_clearance)
    return erode_disk(free, body_radius / vs, outside=False)


def _room():
    vs = 0.1
    occ = np.zeros((30, 20, 25), bool)
    occ[:, :, 0] = True                       # floor slab
    occ[10:14, 5:9, 1:8] = True               # a table, 0.7 m high
    occ[20:24, 12:16, 21:24] = True           # a shelf hanging at 2.0-2.3 m: walk under it
    occ[2:4, 2:4, 15:17] = True               # a lamp at 1.4-1.6 m: blocks
    occ[25, 2, 1] = True                 # 1 cm-class clutter in the clearance layer: ignored? (0.1 m voxel)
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

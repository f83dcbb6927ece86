"""A shelf's bottom board a few centimetres above the floor (supports.select_supports): a support when it is
clear of the floor's band and lies under the boards of its shelf, with its outline kept to the shelf's (the
floor's noise beside the shelf reaches into its height band); a low mat with no board over it is none."""
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.supports import _Region, select_supports

CFG = PerceptionConfig()
DEV2 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "oracle_dev2"


def _grid(x0, x1, y0, y1, z, step=0.01):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def _region(p, idx, z, sigma=0.003):
    from fallrisk_jax.perception.geometry import _hull

    xy = p[idx, :2]
    hull = _hull(xy)
    ext = float(np.ptp(xy, axis=0).max())
    return _Region(z, idx, float(np.prod(np.ptp(xy, axis=0))), hull, ext, sigma=sigma, ref=idx,
                   seen_from="above")


def test_a_bottom_board_is_a_support_kept_to_its_shelfs_outline_and_a_low_mat_is_not():
    board_pts = _grid(0.0, 0.8, 0.0, 0.3, 0.045)
    beside = _grid(0.8, 1.1, 0.0, 0.3, 0.045)  # floor noise beside the shelf in the board's height band
    above_pts = _grid(0.0, 0.8, 0.0, 0.3, 0.40)
    mat_pts = _grid(2.0, 2.8, 2.0, 2.3, 0.045)
    floor_pts = _grid(-3.0, 3.0, -3.0, 3.0, 0.0, step=0.1)
    p = np.concatenate([board_pts, beside, above_pts, mat_pts, floor_pts])
    n = np.cumsum([0, len(board_pts), len(beside), len(above_pts), len(mat_pts), len(floor_pts)])
    floor = _region(p, np.arange(n[4], n[5]), 0.0)
    bottom = _region(p, np.arange(n[0], n[2]), 0.045)  # the board and the noise beside it: 1.1 m long
    board = _region(p, np.arange(n[2], n[3]), 0.40)
    mat = _region(p, np.arange(n[3], n[4]), 0.045)
    assert CFG.min_support_height > 0.045
    sup = select_supports([floor, bottom, board, mat], floor, CFG, p)
    assert [round(s.z, 3) for s in sup] == [0.045, 0.40]
    # the bottom board's outline stops at the shelf's (the board above), not at the noise beside it
    assert float(sup[0].hull[:, 0].max()) < 0.8 + CFG.board_overlap_margin + 1e-9
    assert float(sup[0].hull[:, 0].max()) > 0.75
    assert select_supports([floor, mat, board], floor, CFG, p) == [board]  # a mat: no board over it
    noisy = _region(p, np.arange(n[0], n[1]), 0.045, sigma=0.012)  # its band reaches the floor's
    assert select_supports([floor, noisy, board], floor, CFG, p) == [board]


@pytest.mark.slow
@pytest.mark.skipif(not (DEV2 / "scans" / "scene_08.ply").exists(), reason="needs ../shared/data/oracle_dev2")
def test_rendered_room_book_on_a_bottom_board():
    """oracle_dev2 scene_08: a 0.23 x 0.25 x 0.04 m book lying on shelf_2's bottom board, 0.046 m above the
    floor (under min_support_height). It is found on a support at the board's height, its centre within the
    benchmark's 8 cm of its settled pose (before: lost, its board taken for part of the floor)."""
    from tests.helpers import perceived_nearest

    spec, _, k, dist, com, true = perceived_nearest(DEV2 / "scans", "scene_08", "book_1")
    assert dist < 0.08, (com, true)
    sup = next(s for s in spec.info["supports"] if s["id"] == spec.objects[k].support)
    assert abs(sup["height_above_floor"] - 0.046) < 0.015, sup

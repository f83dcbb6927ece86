"""Shelf panels seen through depth noise: a back or side panel is a vertical slab whose thickness is its own
plus what the sensor's depth noise spreads along the sight lines (``furniture._is_panel`` with ``noise``), and
a piece of a found panel's plane, cut off by what stands in front of it, lies on that panel
(``furniture.on_panel``); compact objects and things standing in front of the panel do not. A thin box seen
end-on is not sparse as its sensor sees it (``furniture._sparse`` across the sight line), a panel seen through
gaps is, also on a real mOSD scan against its labels."""
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import _is_panel, _slab, _sparse, on_panel

CFG = PerceptionConfig()


def _noisy_panel(rng, x0: float, x1: float, z0: float, z1: float, sigma: float, n: int = 600) -> np.ndarray:
    """[n, 3] points of the vertical plane y = 0 between x0-x1, z0-z1, spread by Gaussian depth noise of
    ``sigma`` (m) along the sight lines (here across the plane, along y)."""
    x = rng.uniform(x0, x1, n)
    z = rng.uniform(z0, z1, n)
    return np.stack([x, rng.normal(0.0, sigma, n), z], axis=1)


def _box_front(rng, cx: float, cy: float, w: float, h: float, sigma: float, n: int = 400) -> np.ndarray:
    """[n, 3] the front and one side face of a w x w x h box standing at (cx, cy) on z = 0, depth noise."""
    k = n // 2
    front = np.stack([rng.uniform(cx - w / 2, cx + w / 2, k), np.full(k, cy - w / 2),
                      rng.uniform(0, h, k)], 1)
    side = np.stack([np.full(k, cx + w / 2), rng.uniform(cy - w / 2, cy + w / 2, k), rng.uniform(0, h, k)], 1)
    pts = np.concatenate([front, side])
    pts[:, 1] += rng.normal(0.0, sigma, len(pts))
    return pts


def test_a_noisy_panel_is_a_panel_once_its_noise_is_known_and_a_box_is_not():
    rng = np.random.default_rng(0)
    sigma = 0.025  # noise_k range^2 at about 4 m
    panel = _noisy_panel(rng, 0.0, 0.4, 0.0, 0.3, sigma)
    # its points spread 3.3 sigma (8 cm) across: thicker than a panel without a noise model
    assert _slab(panel)[3] > CFG.panel_thickness
    assert not _is_panel(panel, 0.0, CFG)
    assert _is_panel(panel, 0.0, CFG, noise=sigma)
    # a box 12 cm wide, as noisy, is no panel: it is not wider than a panel
    box = _box_front(rng, 0.0, 0.0, 0.12, 0.25, sigma)
    assert not _is_panel(box, 0.0, CFG, noise=sigma)
    # a cube 30 cm wide is compact: its side face makes it thick whatever the noise
    cube = _box_front(rng, 0.0, 0.0, 0.3, 0.3, 0.002)
    assert not _is_panel(cube, 0.0, CFG, noise=0.002)


def test_a_piece_of_a_found_panel_lies_on_it_and_a_thing_in_front_does_not():
    rng = np.random.default_rng(1)
    sigma = 0.012
    panel = _noisy_panel(rng, 0.0, 0.6, 0.45, 0.75, sigma)  # the back, seen in the compartment above
    lines = [(*_slab(panel), float(panel[:, 2].min()), float(panel[:, 2].max()))]
    # the same back in the compartment below, seen between two objects: 15 cm of it
    piece = _noisy_panel(rng, 0.2, 0.35, 0.1, 0.38, sigma, n=200)
    assert on_panel(piece, lines, sigma, CFG)
    # a book standing 8 cm in front of the back, 4 cm thick
    book = _box_front(rng, 0.3, -0.1, 0.04, 0.25, sigma, n=200)
    assert not on_panel(book, lines, sigma, CFG)
    # the same plane far along it (another shelf against the same wall) is not this panel
    far = _noisy_panel(rng, 1.2, 1.35, 0.1, 0.38, sigma, n=200)
    assert not on_panel(far, lines, sigma, CFG)


def _grid(a0, a1, b0, b1, step=0.01):
    a, b = np.meshgrid(np.arange(a0, a1 + 1e-9, step), np.arange(b0, b1 + 1e-9, step))
    return a.ravel(), b.ravel()


def test_a_thin_box_seen_end_on_is_not_sparse_as_its_sensor_sees_it_and_a_panel_through_gaps_is():
    # a box 6 cm wide (x), 12 cm deep (y, along the sight line) and 21 cm tall, seen from the front (-y):
    # its front face and its top; its longest horizontal axis runs along the sight line, where the side view
    # sees the front face as one column of cells and the top as one row
    x, z = _grid(0.03, 0.09, 0.0, 0.21)
    front = np.stack([x, np.full(x.size, 0.485), z], 1)
    x, y = _grid(0.03, 0.09, 0.485, 0.605)
    top = np.stack([x, y, np.full(x.size, 0.21)], 1)
    box = np.concatenate([front, top])
    assert _sparse(box, CFG)  # from the side, along its longest axis
    assert not _sparse(box, CFG, np.array([1.0, 0.0]))  # across the sight line: its face covers its outline
    # a panel 40 cm wide seen through the gaps between things in front of it: three 2 cm stripes
    x, z = _grid(0.0, 0.4, 0.0, 0.4)
    keep = (x % 0.2) < 0.02
    panel = np.stack([x[keep], np.full(keep.sum(), 0.5), z[keep]], 1)
    assert _sparse(panel, CFG) and _sparse(panel, CFG, np.array([1.0, 0.0]))


OSD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "labelled" / "osd_learn"


@pytest.mark.skipif(not (OSD / "learn29_labels.npz").exists(),
                    reason="needs ../shared/data/labelled/osd_learn")
def test_on_a_real_scan_a_thin_box_seen_end_on_is_an_object():
    """mOSD learn29 (Kinect, occluded objects): a box 6 cm wide and 21 cm tall stands end-on in front of a
    flat box; each true object has a reported object with point IoU >= 0.5 (the thin one was furniture)."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import _o3d_cloud, load_input

    cloud = load_input(OSD / "learn29.pcd")
    lab = np.load(OSD / "learn29_labels.npz")["label"].astype(np.int64)
    lab = lab[np.isfinite(np.asarray(_o3d_cloud(OSD / "learn29.pcd")[0], float)).all(axis=1)]
    assert len(lab) == len(np.asarray(cloud.points))
    gt = np.where(lab >= 20, lab // 10, -1)
    spec, seg = perceive(cloud)
    pred = np.asarray(seg.labels)
    for g in np.unique(gt[gt >= 0]):
        m = gt == g
        iou = max(float((m & (pred == k)).sum() / (m | (pred == k)).sum()) for k in range(len(spec.objects)))
        assert iou >= 0.5, (g, iou)

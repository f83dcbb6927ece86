"""Shelf panels seen through depth noise: a back or side panel is a vertical slab whose thickness is its own
plus what the sensor's depth noise spreads along the sight lines (``furniture._is_panel`` with ``noise``), and
a piece of a found panel's plane, cut off by what stands in front of it, lies on that panel
(``furniture.on_panel``); compact objects and things standing in front of the panel do not."""
import numpy as np

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import _is_panel, _slab, on_panel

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

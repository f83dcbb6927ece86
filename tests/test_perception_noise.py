"""Support surfaces: a surface's height spread is bounded by the depth-noise model where the sensor is known
(``supports._noise_cap``), so that a thin thing lying on a mostly covered board does not widen the board's
height band over itself."""
import math

import numpy as np

from fallrisk_jax.perception import PerceptionConfig
from fallrisk_jax.perception.supports import _horizontal_regions, _noise_cap

SEAT_Z = 0.45


def _seat_with_book(book: bool, sigma: float = 0.003, seed: int = 0):
    """A 2 x 2 m floor and a 0.42 x 0.42 m seat at 0.45 m, every point seen with ``sigma`` height noise; with
    ``book``, a 0.30 x 0.22 m book 3 cm thick lying on the seat hides the seat under it, its side faces
    counted as upward-facing as well (on the 3 cm normals grid a thin object's edges blend with its top: their
    heights fill the gap between the seat and the book's top, as in the rendered rooms). Returns (points,
    book-top mask)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(-1.0, 1.0, 0.02), np.arange(-1.0, 1.0, 0.02))
    floor = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    x, y = np.meshgrid(np.arange(0.0, 0.42, 0.01), np.arange(0.0, 0.42, 0.01))
    seat = np.stack([x.ravel(), y.ravel(), np.full(x.size, SEAT_Z)], axis=1)
    under = (np.abs(seat[:, 0] - 0.2) < 0.15) & (np.abs(seat[:, 1] - 0.2) < 0.11)  # x 0.05-0.35, y 0.09-0.31
    top = np.zeros(len(seat), bool)
    sides = np.zeros((0, 3))
    if book:
        seat[under, 2] += 0.03
        top = under
        t = np.arange(0.0, 1.0, 0.01)
        edge = np.concatenate([np.stack([0.05 + 0.3 * t, np.full_like(t, y0)], 1) for y0 in (0.09, 0.31)] +
                              [np.stack([np.full_like(t, x0), 0.09 + 0.22 * t], 1) for x0 in (0.05, 0.35)])
        sides = np.concatenate([np.column_stack([edge, np.full(len(edge), z)])
                                for z in np.arange(SEAT_Z, SEAT_Z + 0.03, 0.006)])
    pts = np.concatenate([floor, seat, sides])
    pts[:, 2] += rng.normal(0.0, sigma, len(pts))
    return pts, np.concatenate([np.zeros(len(floor), bool), top, np.zeros(len(sides), bool)])


def _seat_region(pts, noise):
    cfg = PerceptionConfig()
    regs = _horizontal_regions(pts, np.ones(len(pts), bool), cfg, noise)
    seat = [r for r in regs if abs(r.z - SEAT_Z) < 0.03]
    assert len(seat) == 1, [(round(r.z, 3), len(r.idx)) for r in regs]
    return seat[0], cfg


def test_a_book_on_a_covered_seat_stays_out_of_the_seats_band_where_the_noise_is_known():
    pts, top = _seat_with_book(True)
    noise = np.full(len(pts), 0.003)
    cap = _noise_cap(noise, np.arange(len(pts)), PerceptionConfig())
    assert math.isclose(cap, math.hypot(1.5 * 0.003, 0.01 / math.sqrt(12.0)))

    reg, cfg = _seat_region(pts, noise)
    band = max(cfg.plane_tol, cfg.band_sigmas * reg.sigma)  # the segment stage's support band
    assert reg.sigma <= cap + 1e-12
    assert abs(reg.z - SEAT_Z) < 0.01, reg.z  # the seat, not the book
    in_band = np.abs(pts[top, 2] - reg.z) < band
    assert in_band.mean() < 0.05, in_band.mean()  # the book's top is searched as an object

    # without a noise model the book's top spreads the measured heights: the band covers much of the book
    reg0, _ = _seat_region(pts, None)
    band0 = max(cfg.plane_tol, cfg.band_sigmas * reg0.sigma)
    assert reg0.sigma > cap
    assert (np.abs(pts[top, 2] - reg0.z) < band0).mean() > 0.5


def test_the_cap_does_not_hide_a_plain_surfaces_own_noise():
    """A seat with nothing on it keeps its measured spread (the true 3 mm), with or without the model; a
    model of no noise (zeros: no sensor known) caps nothing."""
    pts, _ = _seat_with_book(False)
    for noise in (np.full(len(pts), 0.003), np.zeros(len(pts)), None):
        reg, _ = _seat_region(pts, noise)
        assert 0.0024 < reg.sigma < 0.0036, (reg.sigma, None if noise is None else noise[0])
    assert _noise_cap(np.zeros(10), np.arange(10), PerceptionConfig()) == math.inf
    off = PerceptionConfig(surface_noise_factor=0.0)
    assert _noise_cap(np.full(10, 0.003), np.arange(10), off) == math.inf


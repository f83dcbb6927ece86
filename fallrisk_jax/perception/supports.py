"""Stage 3, horizontal surfaces: height-histogram peaks split into xy regions, merged, their lower layer."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import inside_convex
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import (
    _cell_stats,
    _clusters,
    _hull,
    _min_area_rect,
    depth_noise,
    unique_cells,
)

log = logging.getLogger(__name__)


@dataclass
class _Region:
    z: float
    idx: np.ndarray  # indices into the downsampled cloud
    area: float
    hull: np.ndarray  # convex CCW xy
    extent: float
    sigma: float = 0.003  # measured spread (1.4826 MAD) of its inlier heights
    ref: np.ndarray | None = None  # the inliers of its own height band (before merging), for the noise map
    noise_cap: float = math.inf  # m, the most depth noise can spread its heights (inf: no sensor known)
    seen_from: str = "unknown"  # "above": a sensor saw its top face; "below": its underside only (a ceiling,
    #                             a table's underside, a board above every sensor); "unknown": no sensor known
    carries: bool = False  # something rests on it (``view_side``): a cluster seen above it past its edge
    covered: bool = False  # inferred from a small seen patch, its structure and what rests on it (covered.py)


def _noise_cap(noise: np.ndarray | None, idx: np.ndarray, cfg: PerceptionConfig) -> float:
    """The largest height spread (m) that depth noise gives the surface of points ``idx``: ``cfg.
    surface_noise_factor`` times the median noise sigma of its points (``noise``: per point, 0 where no
    sensor is known), combined with the voxel's quantisation (``cfg.voxel`` / sqrt(12)); inf without a
    noise model."""
    if noise is None or cfg.surface_noise_factor <= 0 or len(idx) == 0:
        return math.inf
    s = float(np.median(noise[idx]))
    if not s > 0:
        return math.inf
    return math.hypot(cfg.surface_noise_factor * s, cfg.voxel / math.sqrt(12.0))


def _spread(z: np.ndarray, z0: float, cap: float, cfg: PerceptionConfig) -> float:
    """A surface's height sigma: the robust spread (1.4826 MAD) of its heights ``z`` about ``z0``, at most
    ``cap`` (what depth noise can spread it: what is spread wider is thin things lying on it) and at least
    ``cfg.min_surface_sigma``."""
    return max(min(1.4826 * float(np.median(np.abs(z - z0))), cap), cfg.min_surface_sigma)


def _horizontal_regions(p: np.ndarray, up_mask: np.ndarray, cfg: PerceptionConfig,
                        noise: np.ndarray | None = None, patches: list | None = None) -> list[_Region]:
    """Large flat upward-facing regions (engine frame ``p``).

    Peaks of the height histogram of upward-facing points; each peak's band half-width follows the measured
    spread of its inlier heights (robust MAD); a band is split into xy-connected regions (``cfg.grid``
    raster, closed by one cell) and regions of at least ``cfg.min_support_area`` kept. ``noise``: per point,
    the depth-noise sigma (m) from the nearest known sensor (0 where none is known): a region's height sigma
    is at most what that noise gives it (``_noise_cap``): a book lying flat on a board is 2-4 cm thick, inside
    the board's height band, and widens the measured spread of the band to 3-5 times the sensor's noise.
    """
    from scipy import ndimage

    z = p[:, 2]
    cand = np.flatnonzero(up_mask)
    if len(cand) == 0:
        return []
    zc = z[cand]
    bw = cfg.height_bin
    bins = np.arange(zc.min() - 0.01, zc.max() + 0.015, bw)
    min_pts = cfg.min_region_points
    out: list[_Region] = []
    cell_area = cfg.grid ** 2
    for _ in range(cfg.max_height_peaks):
        if len(cand) < min_pts:
            break
        hist, edges = np.histogram(zc, bins=bins)
        hist = ndimage.gaussian_filter1d(hist.astype(float), 1.0)
        if hist.max() < cfg.min_peak_count:
            break
        k = int(np.argmax(hist))
        z0 = 0.5 * (edges[k] + edges[k + 1])
        w = cfg.peak_band_init
        for _it in range(4):
            band = np.abs(zc - z0) < w
            if not band.any():
                break
            z0 = float(np.median(zc[band]))
            s = 1.4826 * float(np.median(np.abs(zc[band] - z0)))
            w = float(np.clip(cfg.peak_band_sigmas * s, cfg.peak_band_min, cfg.peak_band_max))
        band = np.abs(zc - z0) < w
        band |= np.abs(zc - 0.5 * (edges[k] + edges[k + 1])) < 0.6 * bw
        sel = cand[band]
        cand, zc = cand[~band], zc[~band]
        if len(sel) < cfg.min_band_points:
            continue
        q = np.floor(p[sel, :2] / cfg.grid).astype(np.int64)
        q0 = q.min(axis=0)
        q -= q0
        img = np.zeros(tuple(q.max(axis=0) + 1), bool)
        img[q[:, 0], q[:, 1]] = True
        closed = ndimage.binary_closing(np.pad(img, 2), structure=np.ones((3, 3)))[2:-2, 2:-2] | img
        lab_img, nlab = ndimage.label(closed, structure=np.ones((3, 3)))
        lab = lab_img[q[:, 0], q[:, 1]] - 1
        n_pts = np.bincount(lab, minlength=nlab)  # per region: points, and cells of the closed raster
        n_cells = np.bincount(lab_img.ravel(), minlength=nlab + 1)[1:]
        for r in range(nlab):
            if n_pts[r] < min_pts:
                continue
            area = float(n_cells[r]) * cell_area
            if area < cfg.min_support_area and patches is None:
                continue
            ri = sel[lab == r]
            try:
                hull = _hull(p[ri, :2])
            except InputError:
                continue
            _, _, sx, sy, _ = _min_area_rect(p[ri, :2])
            zr = float(np.median(z[ri]))
            reg = _Region(zr, ri, area, hull, max(sx, sy))
            reg.noise_cap = _noise_cap(noise, ri, cfg)
            reg.sigma = _spread(z[ri], zr, reg.noise_cap, cfg)
            reg.ref = ri
            if patches is not None and area < cfg.min_support_area:
                patches.append(reg)
            else:
                out.append(reg)
    return [_lower_layer(p, r, cfg) for r in _merge_regions(p, out, cfg)]


def _merge_regions(p: np.ndarray, regs: list, cfg: PerceptionConfig) -> list:
    """A region lying over a larger one within a few noise widths of its height is the same surface (its noisy
    tail, or thin objects on it): merge it into the larger one (which keeps its height)."""
    regs = sorted(regs, key=lambda r: -len(r.idx))
    out: list = []
    for r in regs:
        for b in out:
            sub = p[r.idx[:: max(1, len(r.idx) // 300)], :2]
            if abs(r.z - b.z) < max(cfg.merge_dz, cfg.merge_sigmas * b.sigma, cfg.merge_sigmas * r.sigma) \
                    and inside_convex(b.hull, sub, margin=-cfg.merge_margin).mean() > cfg.merge_inside_share:
                b.idx = np.concatenate([b.idx, r.idx])
                break
        else:
            out.append(r)
    for b in out:
        b.hull = _hull(p[b.idx, :2])
        cells = unique_cells(np.floor(p[b.idx, :2] / cfg.grid).astype(np.int64))
        b.area = max(b.area, len(cells) * cfg.grid ** 2)
    return out


def _lower_layer(p: np.ndarray, reg: _Region, cfg: PerceptionConfig) -> _Region:
    """A flat object lying on a support (a laptop on a chair seat, a book flat on a board) is a second layer
    of upward-facing points 1-3 cm above it, inside the support's height band when the depth noise is about as
    large as the object is thick; the support is the lower layer.

    The per-cell median heights (``cfg.grid`` cells with >= ``cfg.layer_cell_points`` points: precise to
    sigma / 2 where one point is not) are split in two at the best 1-D two-means threshold. Two layers of
    >= ``cfg.layer_min_cells`` cells each, more than ``cfg.layer_min_sep`` apart and by more than
    ``cfg.layer_sep_spreads`` (4) times the larger layer's spread of cell medians (a tilted or ramped surface
    gives about 2.7), are a support and what lies on it: the region keeps the lower layer's points, height,
    spread and noise reference (its outline and area stay those of both: the support runs on under the
    object), so the upper layer is searched for objects like anything else standing on the support."""
    xy, z = p[reg.idx, :2], p[reg.idx, 2]
    _, inv, cnt, med, _ = _cell_stats(xy, z, cfg.grid)
    min_cells = cfg.layer_min_cells
    ok = np.flatnonzero(cnt >= cfg.layer_cell_points)
    if len(ok) < 2 * min_cells:
        return reg
    m = np.sort(med[ok])
    n = len(m)
    c1, c2 = np.cumsum(m), np.cumsum(m ** 2)
    t = np.arange(min_cells, n - min_cells + 1)  # lower layer: m[:t]
    within = (c2[t - 1] - c1[t - 1] ** 2 / t) + (c2[-1] - c2[t - 1] - (c1[-1] - c1[t - 1]) ** 2 / (n - t))
    k = int(t[np.argmin(within)])
    lo, hi = m[:k], m[k:]

    def spread(a):
        return 1.4826 * float(np.median(np.abs(a - np.median(a))))

    sep = float(np.median(hi) - np.median(lo))
    if sep <= cfg.layer_min_sep or sep <= cfg.layer_sep_spreads * max(spread(lo), spread(hi), 1e-4):
        return reg
    z_mid = float(np.median(lo)) + 0.5 * sep
    keep = med[inv] < z_mid  # points of lower-layer cells (sparser cells by their own median)
    if keep.sum() < cfg.layer_min_points:
        return reg
    ri = reg.idx[keep]
    zr = float(np.median(p[ri, 2]))
    out = _Region(zr, ri, reg.area, reg.hull, reg.extent, noise_cap=reg.noise_cap)
    out.sigma = _spread(p[ri, 2], zr, reg.noise_cap, cfg)
    out.ref = ri
    log.debug("support at %.3f: lower layer %.3f (%d cells) under a layer %.1f cm higher (%d cells)",
              reg.z, zr, len(lo), 100 * sep, len(hi))
    return out


def _top_board_outline(p: np.ndarray, supports: list, i: int, cfg: PerceptionConfig) -> np.ndarray:
    """The outline (convex, CCW) that the top board ``i`` of a piece of furniture (nothing above it) reaches:
    its seen hull grown to the hulls of the boards below it (lower, overlapping in xy). A shelf's boards share
    one footprint; its top board, about as high as the sensors, is seen at a grazing angle and, where objects
    stand on it, shows only its front strip, while the boards below, seen into from the front (each in part:
    objects hide their backs), together show how wide and deep the shelf is. Under a board above, what lies
    past a board's seen outline is bounded by the compartment (panels, the back) and the outline stays the
    seen one."""
    r = supports[i]
    m = -cfg.board_overlap_margin
    low = [s.hull for s in supports if s.z < r.z - cfg.board_gap and
           (inside_convex(s.hull, r.hull, margin=m).any() or inside_convex(r.hull, s.hull, margin=m).any())]
    if not low:
        return r.hull
    return _hull(np.concatenate([r.hull] + low))


def view_side(p: np.ndarray, regions: list, seen_up: np.ndarray | None, eyes: np.ndarray | None,
              cfg: PerceptionConfig) -> None:
    """Set each region's ``seen_from`` and ``carries`` (in place; engine frame ``p`` [M, 3], ``eyes`` [E, 3]).

    A support is a surface seen from above. A horizontal surface faces the sensor that saw it, so its points'
    normals, oriented toward that sensor, face up exactly when the sensor is above it: ``seen_up`` [M] (bool,
    ``gravity.seen_from_above``) says so per point, for some known sensor. A region is seen from above when at
    least ``cfg.seen_above_share`` of its points are, else from below: a ceiling, a table's underside seen
    from a low sensor, a board above every sensor.

    A surface seen from below is not a support itself; it is the underside of a board whose top the scan does
    not show when something is seen resting on that top (``carries``): a cluster (``cfg.cluster_radius``) of
    at least ``cfg.min_object_points`` points over the region's outline, higher than its band and
    ``cfg.rest_noise_sigmas`` depth-noise sigmas at its range (``geometry.depth_noise``), and seen past the
    board's edge: the sight line from a sensor below to most of its points (``cfg.past_edge_share``) meets
    the board's plane outside the board's outline. What is seen through the plane inside the outline (a
    ceiling's recessed lights, a ceiling's depth noise) is not on it. Without a known sensor (``seen_up``
    None) a region is "unknown"; ``carries`` is then the same cluster test without the sight lines, made only
    above ``cfg.ceiling_height`` (the only place ``select_supports`` asks). Regions too small to be supports
    are not tested (``carries`` False unless seen from above)."""
    known = seen_up is not None and eyes is not None and len(eyes) > 0
    for r in regions:
        if known:
            r.seen_from = "above" if float(np.mean(seen_up[r.idx])) >= cfg.seen_above_share else "below"
        else:
            r.seen_from = "unknown"
        r.carries = r.seen_from == "above"
        if r.carries or r.area < cfg.min_support_area or r.extent < cfg.min_support_extent or \
                (not known and r.z <= cfg.ceiling_height):
            continue  # no support either way, or (no sensor) low enough: select_supports does not ask
        band = max(cfg.plane_tol, cfg.band_sigmas * r.sigma)
        noise = depth_noise(p[r.idx], eyes if known else None, cfg.noise_k)
        lo = r.z + max(band, cfg.rest_noise_sigmas * noise)
        z = p[:, 2]
        cand = np.flatnonzero((z > lo) & (z < r.z + cfg.max_headroom))
        cand = cand[inside_convex(r.hull, p[cand, :2], margin=0.0)]
        if len(cand) < cfg.min_object_points:
            continue
        lab = _clusters(p[cand], cfg.cluster_radius)
        for j in np.flatnonzero(np.bincount(lab) >= cfg.min_object_points):
            q = p[cand[lab == j]]
            if not known:
                r.carries = True
                break
            past = np.zeros(len(q), bool)
            for e in eyes[eyes[:, 2] < r.z]:  # the sight line from e to q meets the board's plane at x
                t = (r.z - e[2]) / np.maximum(q[:, 2] - e[2], 1e-9)
                x = e[:2] + t[:, None] * (q[:, :2] - e[:2])
                past |= ~inside_convex(r.hull, x, margin=0.0)
            if float(np.mean(past)) >= cfg.past_edge_share:
                r.carries = True
                break


def select_supports(regions: list, floor_region: _Region, cfg: PerceptionConfig,
                    p: np.ndarray | None = None) -> list:
    """The support surfaces: the horizontal regions other than the floor that are large and long enough and
    above the floor by ``cfg.min_support_height``, lowest first (then largest first), and seen from above
    (``view_side``). A region seen from below is the underside of a board: a support (its top, which the scan
    does not show: reported ``"seen": false``) only when something is seen resting on it (``carries``); a
    ceiling or a bare table's underside is none. Without a known sensor, a region higher than
    ``cfg.ceiling_height`` with nothing resting on it is taken for a ceiling."""
    def kept(r):
        if r.seen_from == "below":
            return r.carries
        if r.seen_from == "unknown" and r.z > cfg.ceiling_height:
            return r.carries
        return True

    big = [r for r in regions if r is not floor_region and r.extent >= cfg.min_support_extent
           and r.area >= cfg.min_support_area and kept(r)]
    supports = [r for r in big if r.z > cfg.min_support_height]

    def band(r):
        return max(cfg.plane_tol, cfg.band_sigmas * r.sigma)

    m = -cfg.board_overlap_margin
    for r in big:
        if r.z > cfg.min_support_height or r.z - band(r) <= band(floor_region):
            continue
        above = [s for s in supports if s.z > r.z + cfg.board_gap and (
            inside_convex(s.hull, r.hull, margin=m).any() or inside_convex(r.hull, s.hull, margin=m).any())]
        if not above:
            continue
        if p is not None:  # the board lies between the panels that bound the boards above: not the floor
            out = _hull(np.concatenate([s.hull for s in above]))  # noise beside the shelf in its band
            keep = r.idx[inside_convex(out, p[r.idx, :2], margin=m)]
            if len(keep) < cfg.min_region_points:
                continue
            try:
                hull = _hull(p[keep, :2])
            except InputError:
                continue
            _, _, sx, sy, _ = _min_area_rect(p[keep, :2])
            cells = unique_cells(np.floor(p[keep, :2] / cfg.grid).astype(np.int64))
            r = _Region(r.z, keep, len(cells) * cfg.grid ** 2, hull, max(sx, sy), sigma=r.sigma,
                        ref=keep if r.ref is None else np.intersect1d(r.ref, keep), noise_cap=r.noise_cap,
                        seen_from=r.seen_from, carries=r.carries)
            if r.area < cfg.min_support_area or r.extent < cfg.min_support_extent:
                continue
        supports.append(r)
    supports.sort(key=lambda r: (r.z, -r.area))
    return supports

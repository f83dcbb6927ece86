"""Stage 2, gravity and floor: normals (Open3D) and the depth-noise model, the up direction (the densest
normal direction near the frame's prior up), refined by a least-squares fit to the floor; the engine frame
(z up, floor at z = 0) and the horizontal regions in it."""
from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.clean import Cleaned, voxel_downsample
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import structures
from fallrisk_jax.perception.io import PointCloud
from fallrisk_jax.perception.supports import _horizontal_regions, _Region, view_side

log = logging.getLogger(__name__)


class Normals(NamedTuple):
    """Normals and the depth-noise model of the voxels (input frame, metres)."""

    coarse: np.ndarray  # [C, 3] the voxels downsampled to cfg.normal_voxel
    nrm_c: np.ndarray  # [C, 3] their normals
    nrm: np.ndarray  # [M, 3] each voxel's normal (its nearest coarse point's)
    sigma: np.ndarray  # [M] depth noise sigma (m) from the nearest known sensor; 0 without one


class Frame(NamedTuple):
    """The engine frame: p_e = R (s p_in) - t, z up, floor at 0."""

    R: np.ndarray  # [3, 3] rotation input (metres) -> engine
    t_vec: np.ndarray  # [3] (0, 0, floor height)
    p: np.ndarray  # [M, 3] the voxels in the engine frame
    up_mask: np.ndarray  # [M] bool: upward-facing voxels
    regions: list  # [_Region] horizontal regions, heights above the floor
    floor_region: _Region
    floor_visible: bool
    floor_warning: str | None  # the "no floor visible" warning, when the floor is not visible
    eyes: np.ndarray | None  # [E, 3] sensor positions in the engine frame, when known
    seen_up: np.ndarray | None = None  # [M] bool: the voxel's normal, oriented toward a known sensor, is up
    patches: tuple = ()  # [_Region] upward-facing regions too small for a support (covered.covered_supports)


def normals(cl: Cleaned, cfg: PerceptionConfig) -> Normals:
    """Normals on the coarse grid, copied to the voxels, and the depth noise sigma = noise_k * range^2 from
    the nearest known sensor position."""
    vox = cl.vox
    coarse, _ = voxel_downsample(vox, cfg.normal_voxel)
    nrm_c = _normals(coarse, cfg)
    nrm = nrm_c[cKDTree(coarse).query(vox, workers=-1)[1]]
    if cl.cloud.viewpoints is not None and len(cl.cloud.viewpoints):
        vp = np.asarray(cl.cloud.viewpoints, float) * cl.scale
        rng_ = np.min(np.linalg.norm(vox[:, None, :] - vp[None, :, :], axis=2), axis=1)
        sigma = cfg.noise_k * rng_ ** 2
    else:
        sigma = np.zeros(len(vox))
    return Normals(coarse, nrm_c, nrm, sigma)


def gravity_and_floor(cl: Cleaned, nr: Normals, cfg: PerceptionConfig) -> Frame:
    """Up from the normals, the floor (the lowest large horizontal region; a second pass when the floor's
    plane fit disagrees with the normals by more than ``cfg.floor_refit_deg``), its height re-centred on all
    points near it, and the engine frame. Appends the "no floor visible" warning to ``cl.warnings`` when the
    floor is small or points lie below it."""
    src, vox, sigma, nrm = cl.src, cl.vox, nr.sigma, nr.nrm
    warnings = cl.warnings
    up = _estimate_up(nr.coarse, nr.nrm_c, cl.cloud, cfg)
    cos_h = math.cos(math.radians(cfg.horizontal_deg))
    floor_region = None
    floor_visible = True
    floor_warning = None
    for _pass in range(2):
        R = _rotation_to_z(up)
        p = vox @ R.T
        up_mask = np.abs(nrm @ up) > cos_h
        patches: list = []
        regions = _horizontal_regions(p, up_mask, cfg, sigma if sigma.any() else None, patches)
        big = [r for r in regions if r.area >= cfg.min_floor_area]
        if not big and regions:  # nothing floor-sized: fall back on the largest horizontal surface
            big = [max(regions, key=lambda r: r.area)]
        if not big:
            raise InputError(f"{src}: no horizontal surface found (no floor, table or shelf facing up); "
                             f"scan a scene that shows the floor or a support surface")
        floor_region = min(big, key=lambda r: r.z)
        fp = p[floor_region.idx]
        # refine up with a least-squares plane through the floor region (engine frame), then back
        c = fp.mean(axis=0)
        _, _, vt = np.linalg.svd(fp - c, full_matrices=False)
        nz = vt[2] if vt[2][2] > 0 else -vt[2]
        up_new = R.T @ nz
        up_new /= np.linalg.norm(up_new)
        if _pass == 0:
            if float(up_new @ up) > math.cos(math.radians(cfg.floor_refit_deg)):
                break  # the floor fit agrees with the normals: the regions of this pass stand
            up = up_new
    z_floor = floor_region.z
    zt = np.clip(cfg.floor_band_sigmas * sigma, cfg.floor_band_min, cfg.floor_band_max)
    in_floor = np.zeros(len(p), bool)
    in_floor[floor_region.idx] = True
    for _it in range(3):  # re-centre the floor height on all points near it (noise is symmetric)
        m = (np.abs(p[:, 2] - z_floor) < zt) & (up_mask | in_floor)
        z_floor = float(np.median(p[m, 2]))
    below = float(np.mean(p[:, 2] < z_floor - cfg.below_floor_depth))
    # engine frame: rotate up to z, floor at 0
    t_vec = np.array([0.0, 0.0, z_floor])
    p = p - t_vec
    for r in regions + patches:
        r.z -= z_floor
    eyes = seen_up = None
    if cl.cloud.viewpoints is not None and len(cl.cloud.viewpoints):
        vp = np.asarray(cl.cloud.viewpoints, float) * cl.scale
        eyes = vp @ R.T - t_vec
        seen_up = seen_from_above(vox, nrm, up, vp)
    view_side(p, regions, seen_up, eyes, cfg)
    for r in patches:  # which side a sensor saw them from (view_side's first test; too small to carry)
        r.seen_from = "unknown" if seen_up is None or eyes is None or not len(eyes) else (
            "above" if float(np.mean(seen_up[r.idx])) >= cfg.seen_above_share else "below")
    fband = max(cfg.plane_tol, cfg.band_sigmas * floor_region.sigma)
    big_enough = floor_region.area >= cfg.floor_visible_area
    if below > cfg.max_below_floor_share or not (
            big_enough or _floor_by_structure(p, floor_region, regions, eyes, fband, cfg)):
        floor_visible = False
        warnings.append(f"{src}: no floor visible; using the lowest large horizontal surface "
                        f"({floor_region.area:.2f} m^2) as the floor, heights are relative to it")
        floor_warning = warnings[-1]
        log.warning(floor_warning)
    return Frame(R, t_vec, p, up_mask, regions, floor_region, floor_visible, floor_warning, eyes, seen_up,
                 tuple(patches))


def seen_from_above(pts: np.ndarray, nrm: np.ndarray, up: np.ndarray, eyes: np.ndarray) -> np.ndarray:
    """[N] bool: the normal ``nrm`` [N, 3] of each point ``pts`` [N, 3], oriented toward one of the sensors
    ``eyes`` [E, 3] (the side of the surface a sensor can see), faces up (``up`` [3]) for some sensor. For a
    horizontal surface: some sensor is above it. All in one frame (metres)."""
    d = nrm @ up
    out = np.zeros(len(pts), bool)
    for e in np.asarray(eyes, float).reshape(-1, 3):
        out |= np.einsum("ij,ij->i", nrm, e - pts) * d > 0
    return out


def _floor_by_structure(p: np.ndarray, floor: _Region, regions: list, eyes: np.ndarray | None, band: float,
                        cfg: PerceptionConfig) -> bool:
    """Whether the lowest large horizontal surface ``floor`` is the floor by its structure, whatever its seen
    area (engine frame, floor at 0): at least ``cfg.min_floor_area``, a known sensor above it at a height a
    sensor is carried at (``cfg.floor_eye_min``-``cfg.floor_eye_max``), and furniture standing on it: a
    support seen from above (``supports.view_side``) whose points belong to a connected structure
    (``cfg.structure_cell`` grid, gaps under ``cfg.structure_gap`` bridged: ``furniture.structures``)
    reaching down to the surface's band (within ``band`` + ``cfg.structure_gap``). A table top seen alone
    (nothing below it seen) has nothing standing on it that carries a support."""
    if floor.area < cfg.min_floor_area or eyes is None or not len(eyes):
        return False
    if not ((eyes[:, 2] >= cfg.floor_eye_min) & (eyes[:, 2] <= cfg.floor_eye_max)).any():
        return False
    sups = [r for r in regions if r is not floor and r.seen_from == "above" and r.z > cfg.min_support_height
            and r.area >= cfg.min_support_area]
    if not sups:
        return False
    plab, cen, lab = structures(p, band, max(r.z for r in sups) + band, cfg)
    if len(lab) == 0:
        return False
    low = np.full(lab.max() + 1, np.inf)  # each structure's lowest cell
    np.minimum.at(low, lab, cen[:, 2])
    for r in sups:
        ls = plab[r.idx]
        ls = np.unique(ls[ls >= 0])
        if len(ls) and float(low[ls].min()) < band + cfg.structure_gap:
            return True
    return False


def _normals(pts: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius, max_nn=cfg.normal_nn))
    return np.asarray(pc.normals)


def _rotation_to_z(up: np.ndarray) -> np.ndarray:
    """Rotation ``R`` with ``R @ up = z`` (the smallest one)."""
    up = up / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


PRIORS = {"camera": (0.0, -1.0, 0.0), "z_up": (0.0, 0.0, 1.0), "y_up": (0.0, 1.0, 0.0)}


def _estimate_up(pts: np.ndarray, nrm: np.ndarray, cloud: PointCloud, cfg: PerceptionConfig) -> np.ndarray:
    if cfg.up_vector() is not None:
        u = np.asarray(cfg.up_vector(), float)
        return u / np.linalg.norm(u)
    prior = PRIORS.get(cloud.frame_hint)
    rng = np.random.default_rng(0)
    n = nrm
    if prior is not None:
        prior = np.asarray(prior)
        d = n @ prior
        n = n * np.sign(d)[:, None]
        n = n[np.abs(d) > math.cos(math.radians(cfg.up_cone_deg))]
    if len(n) < cfg.up_min_normals:
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or "
                         f"shelf facing up); scan a scene that shows the floor or a support surface")
    sub = n[rng.choice(len(n), min(len(n), cfg.up_samples), replace=False)]
    seeds = sub[rng.choice(len(sub), min(len(sub), cfg.up_seeds), replace=False)]
    cos8 = math.cos(math.radians(cfg.up_vote_deg))
    # the seeds' votes in blocks of rows: the same counts without a [seeds, samples] float64 temporary
    score = np.concatenate([np.count_nonzero(np.abs(seeds[i:i + 256] @ sub.T) > cos8, axis=1)
                            for i in range(0, len(seeds), 256)])
    best = seeds[int(np.argmax(score))]
    for deg in (cfg.up_vote_deg, cfg.up_refine_deg):
        d = sub @ best
        m = np.abs(d) > math.cos(math.radians(deg))
        best = (sub[m] * np.sign(d[m])[:, None]).mean(axis=0)
        best /= np.linalg.norm(best)
    if score.max() < max(cfg.up_min_votes, cfg.up_min_vote_share * len(sub)):
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or "
                         f"shelf facing up); scan a scene that shows the floor or a support surface")
    if prior is not None:
        return best if best @ prior > 0 else -best
    # no prior: the floor (the most populated upward-facing height) lies low in the scan
    h = pts @ best
    hz = h[np.abs(nrm @ best) > cos8]
    hist, edges = np.histogram(hz, bins=max(10, int((hz.max() - hz.min()) / cfg.up_hist_bin) + 1))
    peak = edges[int(np.argmax(hist))]
    lo, hi = np.percentile(h, [1, 99])
    return best if (peak - lo) < (hi - peak) else -best

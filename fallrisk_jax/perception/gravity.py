"""Stage 2, gravity: normals (Open3D) and the up direction (the densest normal direction near the frame's
prior up)."""
from __future__ import annotations

import math

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.io import PointCloud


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
    if cfg.up_hint is not None:
        u = np.asarray(cfg.up_hint, float)
        return u / np.linalg.norm(u)
    prior = PRIORS.get(cloud.frame_hint)
    rng = np.random.default_rng(0)
    n = nrm
    if prior is not None:
        prior = np.asarray(prior)
        d = n @ prior
        n = n * np.sign(d)[:, None]
        n = n[np.abs(d) > math.cos(math.radians(cfg.up_cone_deg))]
    if len(n) < 50:
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or shelf "
                         f"facing up); scan a scene that shows the floor or a support surface")
    sub = n[rng.choice(len(n), min(len(n), 20000), replace=False)]
    seeds = sub[rng.choice(len(sub), min(len(sub), 1500), replace=False)]
    cos8 = math.cos(math.radians(8.0))
    score = (np.abs(seeds @ sub.T) > cos8).sum(axis=1)
    best = seeds[int(np.argmax(score))]
    for deg in (8.0, 4.0):
        d = sub @ best
        m = np.abs(d) > math.cos(math.radians(deg))
        best = (sub[m] * np.sign(d[m])[:, None]).mean(axis=0)
        best /= np.linalg.norm(best)
    if score.max() < max(30, 0.02 * len(sub)):
        raise InputError(f"{cloud.source or 'the cloud'}: no horizontal surface found (no floor, table or shelf "
                         f"facing up); scan a scene that shows the floor or a support surface")
    if prior is not None:
        return best if best @ prior > 0 else -best
    # no prior: the floor (the most populated upward-facing height) lies low in the scan
    h = pts @ best
    hz = h[np.abs(nrm @ best) > cos8]
    hist, edges = np.histogram(hz, bins=max(10, int((hz.max() - hz.min()) / 0.01) + 1))
    peak = edges[int(np.argmax(hist))]
    lo, hi = np.percentile(h, [1, 99])
    return best if (peak - lo) < (hi - peak) else -best

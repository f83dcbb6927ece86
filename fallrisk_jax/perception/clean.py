"""Stage 1, clean + units: drop NaN/inf, rescale to metres (``io.to_metres``), voxel-downsample (keeping each
input point's voxel, so that labels go back to the full cloud) with the voxels' mean colours."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.io import PointCloud, to_metres


class Cleaned(NamedTuple):
    """The scan in metres, valid points only, and its voxel grid (input frame)."""

    src: str  # the cloud's source, for messages
    n_in: int  # input points
    valid: np.ndarray  # [n_in] bool: finite points
    cloud: PointCloud  # the valid points' cloud after the unit check (units, viewpoints, frame hint)
    scale: float  # input units -> metres
    pts: np.ndarray  # [n_valid, 3] valid points in metres
    vox: np.ndarray  # [M, 3] voxel centroids (cfg.voxel), metres
    inv: np.ndarray  # [n_valid] voxel of each valid point
    col_v: np.ndarray | None  # [M, 3] mean colour (0-1) per voxel, or None
    warnings: list  # the cloud's warnings and the unit check's; later stages append theirs


def clean(cloud: PointCloud, cfg: PerceptionConfig) -> Cleaned:
    """The valid points of ``cloud`` in metres and their voxels; ``InputError`` for an empty, all-NaN or too
    sparse cloud."""
    src = cloud.source or "the cloud"
    pts_in = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    n_in = len(pts_in)
    if n_in == 0:
        raise InputError(f"{src}: the cloud is empty (0 points); give a scan with points")
    valid = np.isfinite(pts_in).all(axis=1)
    if not valid.any():
        raise InputError(f"{src}: all {n_in} points are NaN/inf; give a scan with valid points")
    warnings = list(cloud.warnings)
    c2 = PointCloud(pts_in[valid], None, src, cloud.kind, cloud.units, 1.0, cloud.frame_hint,
                    cloud.viewpoints)
    c2 = to_metres(c2)
    warnings += [w for w in c2.warnings if w not in warnings]
    scale = c2.scale
    pts = pts_in[valid] * scale
    vox, inv = voxel_downsample(pts, cfg.voxel)
    col_v = _voxel_colours(None if cloud.colors is None
                           else np.asarray(cloud.colors, float).reshape(-1, 3)[valid], inv, len(vox))
    if len(vox) < 100:
        raise InputError(f"{src}: only {len(vox)} distinct {cfg.voxel * 100:.0f} cm cells occupied; "
                         f"give a denser scan of a room")
    return Cleaned(src, n_in, valid, c2, scale, pts, vox, inv, col_v, warnings)


def voxel_downsample(pts: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids ``[M, 3]`` of occupied voxels and the voxel index ``[N]`` of every point."""
    q = np.floor((pts - pts.min(axis=0)) / voxel).astype(np.int64)
    dims = q.max(axis=0) + 1
    key = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    cen = np.stack([np.bincount(inv, pts[:, k], len(cnt)) for k in range(3)], axis=1) / cnt[:, None]
    return cen, inv


def _voxel_colours(colors: np.ndarray | None, inv: np.ndarray, nv: int) -> np.ndarray | None:
    """[nv, 3] mean colour (0-1) of the input points in each voxel, or None when the cloud has no colour."""
    if colors is None:
        return None
    cnt = np.bincount(inv, minlength=nv).astype(np.float64)[:, None]
    return np.stack([np.bincount(inv, weights=colors[:, k], minlength=nv) for k in range(3)], axis=1) / \
        np.maximum(cnt, 1.0)

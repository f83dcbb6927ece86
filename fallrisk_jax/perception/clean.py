"""Stage 1, clean + units: voxel downsampling (with each input point's voxel) and voxel colours."""
from __future__ import annotations

import numpy as np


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

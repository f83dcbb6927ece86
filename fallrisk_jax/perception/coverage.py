"""Stage 7, coverage: how much of each completed object the scan saw.

``seen_fraction`` of an object is the share of the area of its completed shape's exposed surface that lies
within ``cfg.seen_radius`` of one of the object's own scan points (the downsampled points it was segmented
from, engine frame). The exposed surface is, for a box, its top and its four sides (its bottom rests on its
support and no sensor can see it) and, for a sphere, the whole sphere. The surface is sampled on a regular
grid of about ``cfg.seen_step`` per face (a box) or by a Fibonacci lattice of equal-area points (a sphere),
each sample standing for an equal share of its face's area. 1 means every part of the completed surface was
observed; an object seen from one side only (its far half completed by extrusion) is about 0.3-0.5.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def _face_grid(u_len: float, v_len: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (u, v) in [-len/2, len/2] of an n_u x n_v grid of cells about ``step`` wide."""
    nu, nv = max(1, math.ceil(u_len / step)), max(1, math.ceil(v_len / step))
    u = (np.arange(nu) + 0.5) / nu * u_len - u_len / 2
    v = (np.arange(nv) + 0.5) / nv * v_len - v_len / 2
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return uu.ravel(), vv.ravel()


def surface_samples(shape: str, size, center, yaw: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(points [S, 3], area weights [S]) of the exposed surface of a box (top and sides, yaw about z) or a
    sphere (``size[0]`` = 2r), engine frame."""
    c = np.asarray(center, float)
    if shape == "sphere":
        r = 0.5 * float(size[0])
        n = max(16, math.ceil(4.0 * math.pi * r * r / step ** 2))
        k = np.arange(n) + 0.5
        z = 1.0 - 2.0 * k / n
        phi = math.pi * (1.0 + math.sqrt(5.0)) * k
        s = np.sqrt(1.0 - z * z)
        pts = c + r * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
        return pts, np.full(n, 4.0 * math.pi * r * r / n)
    sx, sy, sz = (float(v) for v in size)
    faces = []  # (local points [M, 3], face area)
    u, v = _face_grid(sx, sy, step)
    faces.append((np.stack([u, v, np.full(len(u), sz / 2)], axis=1), sx * sy))  # top
    for sign in (-1.0, 1.0):
        u, v = _face_grid(sy, sz, step)
        faces.append((np.stack([np.full(len(u), sign * sx / 2), u, v], axis=1), sy * sz))  # +-x sides
        u, v = _face_grid(sx, sz, step)
        faces.append((np.stack([u, np.full(len(u), sign * sy / 2), v], axis=1), sx * sz))  # +-y sides
    cy, sn = math.cos(yaw), math.sin(yaw)
    rot = np.array([[cy, -sn, 0.0], [sn, cy, 0.0], [0.0, 0.0, 1.0]])
    pts = np.concatenate([f for f, _ in faces]) @ rot.T + c
    w = np.concatenate([np.full(len(f), a / len(f)) for f, a in faces])
    return pts, w


def seen_fraction(shape: str, size, center, yaw: float, points: np.ndarray, radius: float,
                  step: float) -> float:
    """Share (0-1) of the exposed surface's area within ``radius`` of ``points`` [N, 3] (the module doc)."""
    samples, w = surface_samples(shape, size, center, yaw, step)
    if len(points) == 0:
        return 0.0
    d, _ = cKDTree(np.asarray(points, float)).query(samples, distance_upper_bound=radius)
    return float(w[np.isfinite(d)].sum() / w.sum())

"""Room walls: a support edge that runs along a wall of the room cannot be left that way.

A scene's ``room_size`` ``(sx, sy)`` is the floor's extent centred on the origin (``../shared/spec/
scene-json.md``); with walls (``SceneSpec.room_walls``, else config ``physics.room_walls``) they stand at
``x = +-sx/2`` and ``y = +-sy/2``. A counter pushed against a wall holds its objects on that side as a shelf
back does: ``wall_edges`` marks the edges of a support polygon that face a wall and lie, over their whole
length, within ``gap`` of it, and ``scene.device.build_scene`` adds them to ``Surface.blocked`` (the engine's
exits and toppling off that side are then blocked, ``engine.physics``).
"""
from __future__ import annotations

import numpy as np

FACING_COS = 0.866  # an edge faces a wall when its outward normal is within 30 deg of the wall's


def wall_normals(room_size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The four walls: outward unit normals ``[4, 2]`` (+x, +y, -x, -y), positions ``[4]`` (``n . x = c``)."""
    sx, sy = room_size
    n = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    return n, np.array([sx / 2, sy / 2, sx / 2, sy / 2])


def wall_edges(poly: np.ndarray, room_size: tuple[float, float], gap: float) -> np.ndarray:
    """``[P]`` bool: edge ``i`` (vertex ``i`` to ``i + 1`` of the CCW polygon ``[P, 2]``) faces a wall and
    both its ends are within ``gap`` of it (or beyond it)."""
    poly = np.asarray(poly, float)
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-12)
    out_n = np.stack([e[:, 1], -e[:, 0]], axis=1) / length[:, None]  # CCW: outward is the edge turned -90 deg
    wn, wc = wall_normals(room_size)
    faces = out_n @ wn.T >= FACING_COS  # [P, 4]
    near = np.maximum(wc[None] - a @ wn.T, wc[None] - b @ wn.T) <= gap  # [P, 4]
    return np.any(faces & near, axis=1)


def walls_on(spec, cfg) -> bool:
    """Does ``spec`` have walls: its own ``room_walls`` when it says, else ``cfg.physics.room_walls`` (only
    for a scene with a ``room_size``)."""
    if spec.room_size is None:
        return False
    return bool(cfg.physics.room_walls if spec.room_walls is None else spec.room_walls)

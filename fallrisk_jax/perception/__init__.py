"""Perception: point clouds, meshes and RGB-D frames in; a ``SceneSpec`` of supports and objects out.

``perceive(cloud, cfg)`` (module ``pipeline``) runs the stages (``clean``, ``gravity``, ``supports``,
``segment`` with ``heightmap`` and ``furniture``, ``complete``, ``stacks``, ``coverage``);
``PerceptionConfig`` (module ``config``) holds their settings. Both are imported on first use, so the config
module can import ``PerceptionConfig`` without pulling in scipy, Open3D or the scene format.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from fallrisk_jax.lazy import lazy_getattr

__all__ = ["PerceptionConfig", "perceive"]
_EXPORTS = {"PerceptionConfig": "fallrisk_jax.perception.config",
            "perceive": "fallrisk_jax.perception.pipeline"}


__getattr__ = lazy_getattr(__name__, globals(), _EXPORTS)

if TYPE_CHECKING:  # pragma: no cover
    from fallrisk_jax.perception.config import PerceptionConfig
    from fallrisk_jax.perception.pipeline import perceive

"""Perception: point clouds, meshes and RGB-D frames in; a ``SceneSpec`` of supports and objects out.

``perceive(cloud, cfg)`` (module ``pipeline``) runs the stages (``clean``, ``gravity``, ``supports``,
``segment`` with ``heightmap`` and ``furniture``, ``complete``, ``stacks``, ``coverage``);
``PerceptionConfig`` (module ``config``) holds their settings. Both are imported on first use, so the config
module can import ``PerceptionConfig`` without pulling in scipy, Open3D or the scene format.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = ["PerceptionConfig", "perceive"]
_EXPORTS = {"PerceptionConfig": "fallrisk_jax.perception.config",
            "perceive": "fallrisk_jax.perception.pipeline"}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fallrisk_jax.perception' has no attribute {name!r}")


if TYPE_CHECKING:  # pragma: no cover
    from fallrisk_jax.perception.config import PerceptionConfig
    from fallrisk_jax.perception.pipeline import perceive

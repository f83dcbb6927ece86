"""Perception: point clouds, meshes and RGB-D frames in; a ``SceneSpec`` of supports and objects out.

``perceive(cloud, cfg)`` runs the stages (``clean``, ``gravity``, ``supports``, ``segment`` with ``heightmap``
and ``furniture``, ``complete``, ``stacks``); ``PerceptionConfig`` holds their settings.
"""
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.perceive import perceive

__all__ = ["PerceptionConfig", "perceive"]

"""Any input file -> ``SceneSpec``: scene JSON is parsed, scans (clouds, meshes, RGB-D frames) are perceived.

Host only. :func:`read_input` is the one reader: the CLI's commands, the streaming runner's workers and the
Python API all read inputs through it; :func:`load_scene` is its short form for users who want the scene
alone.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from fallrisk_jax.config import Config, load_config
from fallrisk_jax.errors import InputError


class Input(NamedTuple):
    """One read input: the scene, and for a scan the cloud it came from and its per-point segmentation."""

    spec: object  # SceneSpec (engine frame)
    cloud: object | None  # perception.io.PointCloud, or None for scene JSON
    segmentation: object | None  # perception.segment.Segmentation, or None for scene JSON
    warnings: tuple[str, ...]  # what the reader and perception noticed (a hidden support, no floor, ...)


def read_input(path: str | Path, cfg: Config | None = None) -> Input:
    """Read scene JSON, a point cloud (PLY/PCD/XYZ/PTS/NPY), a mesh (OBJ/PLY/GLB/STL) or an RGB-D folder.

    Scene JSON takes the config's ``material`` defaults for what it leaves unset; a scan is perceived with the
    config's ``perception`` and ``material`` sections. Bad input raises ``InputError`` (one line), and so does
    an input with no objects (nothing to assess: a scene whose ``"objects"`` is empty, a scan in which
    perception finds nothing resting on a support).
    """
    from fallrisk_jax.perception import io as fio
    from fallrisk_jax.scene.spec import SceneSpec

    cfg = load_config() if cfg is None else cfg
    obj = fio.load_input(Path(path), max_points=cfg.input.max_points,
                         material_density=cfg.material.density_kg_m3,
                         material_friction=cfg.material.friction)
    if isinstance(obj, SceneSpec):
        if not obj.objects:
            raise InputError(f"{path}: the scene has no objects; add the objects to assess to \"objects\"")
        return Input(obj, None, None, ())
    from fallrisk_jax.perception.pipeline import perceive

    spec, seg = perceive(obj, cfg)
    if not spec.objects:
        raise InputError(f"{path}: no objects found in the scan (no support surface with something on it); "
                         f"scan the furniture and the objects on it")
    warns = tuple(getattr(obj, "warnings", [])) + tuple(getattr(seg, "warnings", []))
    return Input(spec, obj, seg, warns)


def load_scene(path: str | Path, cfg: Config | None = None):
    """The ``SceneSpec`` of any input (see :func:`read_input`)."""
    return read_input(path, cfg).spec

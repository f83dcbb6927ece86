"""Host-side: a SceneSpec as a trimesh mesh (furniture grey, objects coloured by risk), e.g. for GLB
export."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from fallrisk_jax.report.atomic import atomic_path
from fallrisk_jax.scene.spec import SceneSpec, Solid


def solid_mesh(s: Solid, sections: int = 32) -> trimesh.Trimesh:
    """One occupancy primitive as a watertight mesh, in the engine frame."""
    if s.kind == "box":
        m = trimesh.creation.box(extents=s.size)
    elif s.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3, radius=s.size[0] / 2)
    else:
        m = trimesh.creation.cylinder(radius=s.size[0] / 2, height=s.size[2], sections=sections)
    c, sn = np.cos(s.yaw), np.sin(s.yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -sn, 0], [sn, c, 0], [0, 0, 1]]
    T[:3, 3] = s.center
    m.apply_transform(T)
    return m


def _risk_rgba(v: float) -> np.ndarray:
    import matplotlib

    rgba = matplotlib.colormaps["inferno_r"](0.1 + 0.9 * float(np.clip(v, 0, 1)))
    return (np.array(rgba) * 255).astype(np.uint8)


def scene_mesh(spec: SceneSpec, risks: dict[str, float] | None = None,
               input_frame: bool = True) -> trimesh.Trimesh:
    """All solids as one mesh; objects coloured by ``risks`` (name -> value, normalised by the maximum)."""
    risks = risks or {}
    vmax = max([v for v in risks.values()] + [1e-12])
    parts = []
    for s in spec.solids():
        m = solid_mesh(s)
        if s.owner in risks:
            rgba = _risk_rgba(risks[s.owner] / vmax)
        elif any(o.name == s.owner for o in spec.objects):
            rgba = np.array([90, 140, 220, 255], np.uint8)
        else:
            rgba = np.array([200, 200, 200, 255], np.uint8)
        m.visual.face_colors = np.tile(rgba, (len(m.faces), 1))
        parts.append(m)
    mesh = trimesh.util.concatenate(parts)
    if input_frame:
        mesh.apply_transform(spec.to_input_frame)
    return mesh


def write_scene_mesh(path: str | Path, spec: SceneSpec, risks: dict[str, float] | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        scene_mesh(spec, risks).export(str(tmp))
    return path

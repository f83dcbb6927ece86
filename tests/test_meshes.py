"""Scene -> trimesh mesh: solids land where the rasteriser puts them, with the right volumes."""
import math

import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.meshes import scene_mesh, solid_mesh
from fallrisk_jax.scene import build_scene
from fallrisk_jax.spec import parse_scene

from .helpers import box, cup, scene_dict


def test_solid_meshes_have_closed_form_volumes():
    spec = parse_scene(scene_dict([cup("c", r=0.05, h=0.2), box("b", [0.1, 0.2, 0.3], at=(0.3, 0), yaw_deg=30)]))
    cyl, bx = [solid_mesh(s, sections=256) for s in spec.solids() if s.owner in ("c", "b")]
    assert cyl.is_watertight and bx.is_watertight
    assert cyl.volume == pytest.approx(math.pi * 0.05 ** 2 * 0.2, rel=1e-3)
    assert bx.volume == pytest.approx(0.1 * 0.2 * 0.3, rel=1e-9)
    assert np.allclose(bx.centroid, spec.objects[1].center, atol=1e-9)


def test_scene_mesh_agrees_with_the_voxel_occupancy():
    cfg = load_config()
    spec = parse_scene(scene_dict([cup("c", (0.3, 0.1)), box("b", [0.2, 0.2, 0.2], at=(-0.3, 0.0))]))
    mesh = scene_mesh(spec, {"c": 1.0, "b": 0.0})
    scene = build_scene(spec, cfg)
    occ = np.asarray(scene.grid.occupancy) > 0
    vs = float(scene.grid.voxel_size)
    # points just inside every face of the mesh lie in occupied voxels
    pts = mesh.triangles_center - 1e-3 * mesh.face_normals
    ijk = np.floor((pts - np.asarray(scene.grid.origin)) / vs).astype(int)
    ijk = np.clip(ijk, 0, np.array(occ.shape) - 1)
    assert occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]].all()
    assert mesh.bounds[1][2] == pytest.approx(0.75 + 0.2)

"""Scene -> trimesh mesh: solids land where the rasteriser puts them, with the right volumes."""
import math

import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.report.meshes import scene_mesh, solid_mesh
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene

from .helpers import ball, box, cup, scene_dict


def test_solid_meshes_have_closed_form_volumes():
    spec = parse_scene(scene_dict([cup("c", r=0.05, h=0.2),
                                   box("b", [0.1, 0.2, 0.3], at=(0.3, 0), yaw_deg=30)]))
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


def test_a_sphere_is_rasterised_as_a_ball_not_its_box():
    """The voxels a ball occupies: every voxel whose centre lies inside it (a mesh point just inside its
    surface too), none whose cube cannot touch it (centre farther than r + the cube's half-diagonal); its
    box's corners stay empty."""
    cfg = load_config()
    spec = parse_scene(scene_dict([ball("g", (0.1, 0.05), r=0.2)]))
    scene = build_scene(spec, cfg)
    labels = np.asarray(scene.grid.labels)
    vs = float(scene.grid.voxel_size)
    idx = np.indices(labels.shape).reshape(3, -1).T
    centres = np.asarray(scene.grid.origin) + (idx + 0.5) * vs
    dist = np.linalg.norm(centres - np.array(spec.objects[0].center), axis=1)
    mine = labels.reshape(-1) == 0
    assert mine[dist <= 0.2].all()
    assert not mine[dist > 0.2 + vs * math.sqrt(3) / 2].any()
    mesh = solid_mesh(spec.solids()[-1])
    assert mesh.is_watertight and mesh.volume == pytest.approx(4 / 3 * math.pi * 0.2 ** 3, rel=0.01)
    pts = mesh.vertices - 1e-3 * mesh.vertex_normals
    ijk = np.floor((pts - np.asarray(scene.grid.origin)) / vs).astype(int)
    assert (labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]] == 0).all()

"""The occupancy rasteriser paints each solid in a window of cells around it (``scene.device.raster_window``):
the same occupancy and label grids as painting every solid over the whole grid, for boxes, cylinders and
balls at any yaw, near the grid's faces, and at either voxel size."""
import numpy as np
import pytest

from fallrisk_jax.scene.device import (
    BOX,
    CYLINDER,
    SPHERE,
    Solids,
    occupancy_from_solids,
    raster_groups,
    raster_window,
)


@pytest.mark.parametrize("vs,seed", [(0.1, 0), (0.05, 1), (0.07, 2)])
def test_window_paints_the_cells_of_the_whole_grid(vs, seed):
    rng = np.random.default_rng(seed)
    dims = (40, 32, 24)
    origin = np.array([-1.3, -0.9, 0.0], np.float32)
    span = np.asarray(dims) * vs
    q = 30
    kind = rng.choice([BOX, CYLINDER, SPHERE], q).astype(np.int32)
    half = rng.uniform(0.01, 0.25, (q, 3)) * np.where(rng.random((q, 1)) < 0.2, 3.0, 1.0)  # a few large
    half[kind != BOX, 1] = half[kind != BOX, 0]
    half[kind == SPHERE, 2] = half[kind == SPHERE, 0]
    center = origin + rng.uniform(-0.1, 1.1, (q, 3)) * span  # some past the faces
    valid = np.ones(q, bool)
    valid[-4:] = False  # padding solids paint nothing
    sol = Solids(valid=valid, kind=kind, center=center.astype(np.float32), half=half.astype(np.float32),
                 yaw=rng.uniform(-np.pi, np.pi, q).astype(np.float32), label=np.arange(q, dtype=np.int32),
                 priority=(np.arange(q) % 2).astype(np.int32))
    window = raster_window(half[valid], vs, dims)
    assert all(w <= d and (w == d or w & (w - 1) == 0) for w, d in zip(window, dims, strict=True))
    vsz = np.asarray(vs, np.float32)
    occ, lab = (np.asarray(x) for x in occupancy_from_solids(sol, origin, vsz, dims))
    occ_w, lab_w = (np.asarray(x) for x in occupancy_from_solids(sol, origin, vsz, dims, window))
    assert occ.any() and np.array_equal(occ, occ_w) and np.array_equal(lab, lab_w)
    small = raster_window(half[valid][:3] * 0.1, vs, dims)
    assert all(s <= w for s, w in zip(small, window, strict=True)) and small != tuple(dims)


def test_grouped_windows_paint_the_cells_of_the_whole_grid(vs=0.1, seed=3):
    """Solids painted in groups, each in its own window (``raster_groups``: cups in small windows, tables in
    large ones): the same grids as the whole grid, and fewer cells painted than in one window for all."""
    rng = np.random.default_rng(seed)
    dims = (48, 40, 24)
    origin = np.array([-1.1, -0.7, 0.0], np.float32)
    span = np.asarray(dims) * vs
    q = 28
    kind = rng.choice([BOX, CYLINDER, SPHERE], q).astype(np.int32)
    half = rng.uniform(0.01, 0.08, (q, 3))
    half[:5] = rng.uniform(0.2, 0.6, (5, 3))  # furniture-sized
    half[kind != BOX, 1] = half[kind != BOX, 0]
    half[kind == SPHERE, 2] = half[kind == SPHERE, 0]
    center = origin + rng.uniform(-0.1, 1.1, (q, 3)) * span
    valid = np.ones(q, bool)
    valid[-3:] = False
    sol = Solids(valid=valid, kind=kind, center=center.astype(np.float32), half=half.astype(np.float32),
                 yaw=rng.uniform(-np.pi, np.pi, q).astype(np.float32), label=np.arange(q, dtype=np.int32),
                 priority=(np.arange(q) % 2).astype(np.int32))
    windows, group = raster_groups(half[valid], vs, dims)
    assert 2 <= len(windows) <= 3 and group.shape == (q - 3,)
    group = np.concatenate([group, np.zeros(3, np.int32)])
    one = raster_window(half[valid], vs, dims)
    painted = sum(int(np.prod(windows[g])) for g in group[valid])
    assert painted < 0.5 * (q - 3) * int(np.prod(one))
    for i in np.flatnonzero(valid):  # each solid's window holds it
        own = raster_window(half[i:i + 1], vs, dims)
        assert all(a <= b for a, b in zip(own, windows[group[i]], strict=True))
    vsz = np.asarray(vs, np.float32)
    occ, lab = (np.asarray(x) for x in occupancy_from_solids(sol, origin, vsz, dims))
    occ_g, lab_g = (np.asarray(x) for x in occupancy_from_solids(sol, origin, vsz, dims, one, group, windows))
    assert occ.any() and np.array_equal(occ, occ_g) and np.array_equal(lab, lab_g)


def test_a_chunk_painted_in_place_gives_each_scene_its_own_grids():
    """``stack_to_device`` paints a chunk's scenes into one buffer (``stack_codes``; a padding copy in its
    own slot too) and gives each scene the grids ``to_device`` gives it alone (``stacked_scene``, which the
    streamed runner's scoring program traces, computes them with the same ``_grids``: tests/test_batch.py)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.scene.device import host_scene, needed_shapes, stack_to_device, to_device
    from fallrisk_jax.scene.spec import parse_scene

    from .helpers import cup, scene_dict

    cfg = load_config(None, {"grid.voxel_size_m": "0.1"})
    specs = [parse_scene(scene_dict([cup("c", at)])) for at in ((0.3, 0.2), (-0.2, -0.1))]  # one program
    hosts = [host_scene(s, cfg, needed_shapes(s, cfg)) for s in specs]
    hosts.append(hosts[0])  # a chunk's padding copy
    alone = [to_device(h).grid for h in hosts]
    grid = stack_to_device(hosts).grid
    for i, g in enumerate(alone):
        assert np.array_equal(grid.occupancy[i], g.occupancy) and np.array_equal(grid.labels[i], g.labels)
    assert (np.asarray(alone[0].labels) == 0).any() and not np.array_equal(alone[0].labels, alone[1].labels)

"""Resource guards: a voxel grid past ``grid.max_cells`` is refused before anything is allocated, with one
error line naming the setting to change; normal rooms and large scanned rooms stay within the default."""
import json
import math
import time

import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.errors import InputError
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import parse_scene

from .conftest import DATA, need_shared
from .helpers import TABLE, cup, scene_dict


def _cells_by_hand(vs: float, round_cells: int = 8) -> int:
    """The helper table scene (1.2 x 0.8 m table, bounded by its circumscribed circle, 0.5 m margin, grid
    up to 2.5 m): its padded cell count from the geometry alone."""
    r = math.hypot(TABLE["size"][0] / 2, TABLE["size"][1] / 2) + 0.5
    up = lambda n: math.ceil(n / round_cells) * round_cells  # noqa: E731
    return up(math.ceil(2 * r / vs)) ** 2 * up(math.ceil(2.5 / vs))


def test_limit_is_exact_and_the_count_matches_the_geometry():
    spec = parse_scene(scene_dict([cup("c", (0.0, 0.0))]))
    n = _cells_by_hand(0.05)
    assert math.prod(needed_shapes(spec, load_config(None, {})).grid) == n == 56 ** 3
    build_scene(spec, load_config(None, {"grid.max_cells": str(n)}))  # exactly at the limit: fine
    with pytest.raises(InputError, match=r"grid\.max_cells") as e:
        needed_shapes(spec, load_config(None, {"grid.max_cells": str(n - 1)}))
    assert "grid.voxel_size_m" in str(e.value) and "\n" not in str(e.value)


def test_fine_voxels_refused_before_allocation():
    spec = parse_scene(scene_dict([cup("c", (0.0, 0.0))]))
    cfg = load_config(None, {"grid.voxel_size_m": "0.0001"})  # ~3.6e13 cells: no machine holds that
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"grid\.voxel_size_m \(now 0\.0001 m\)") as e:
        build_scene(spec, cfg)
    assert time.perf_counter() - t0 < 1.0  # refused from arithmetic, not after trying to allocate
    assert f"{_cells_by_hand(0.0001):.3g} cells" in str(e.value)


def test_cli_dev_room_millimetre_voxels_one_line_exit_2_nothing_written(tmp_path, capsys):
    from fallrisk_jax.cli import main

    scene = need_shared("oracle_dev/scenes/scene_00.json")
    out = tmp_path / "out"
    assert main(["score", str(scene), "--out", str(out), "--set", "grid.voxel_size_m=0.001"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "grid.voxel_size_m" in err and "crop" in err
    assert not out.exists() or not any(out.iterdir())


def test_default_limit_fits_every_dev_room_and_a_large_scanned_hall():
    cfg = load_config(None, {})
    need_shared("oracle_dev")
    for f in sorted(DATA.glob("oracle_dev*/scenes/*.json")):
        needed_shapes(parse_scene(json.loads(f.read_text())), cfg)  # no error
    hall = parse_scene(scene_dict([cup("c", (0.0, 0.0))], room={"size": [30.0, 30.0]}))  # 30 x 30 m at 5 cm
    assert 20e6 < math.prod(needed_shapes(hall, cfg).grid) <= cfg.grid.max_cells


def test_batch_padding_past_the_limit_is_refused():
    """Each scene fits alone, but a batch pads to the largest extent on every axis."""
    long_x = parse_scene(scene_dict([cup("c", (0.0, 0.0))], room={"size": [20.0, 1.0]}))
    long_y = parse_scene(scene_dict([cup("c", (0.0, 0.0))], room={"size": [1.0, 20.0]}))
    base = load_config(None, {})
    alone = max(math.prod(needed_shapes(s, base).grid) for s in (long_x, long_y))
    cfg = load_config(None, {"grid.max_cells": str(alone)})
    sh = common_shapes([needed_shapes(s, cfg) for s in (long_x, long_y)])
    with pytest.raises(InputError, match="padded for its batch"):
        build_scene(long_x, cfg, sh)


def test_max_cells_must_be_positive():
    with pytest.raises(InputError, match=r"grid\.max_cells must be > 0"):
        load_config(None, {"grid.max_cells": "0"})


# ---------------------------------------------------------------------------------------------- point budget
def _cloud_files(folder, n=2000):
    """The same n points as binary PLY, ASCII PCD, XYZ text, .npy, .npz and an RGB-D folder of n pixels."""
    from PIL import Image

    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (n, 3)).astype("<f4")
    folder.mkdir(parents=True, exist_ok=True)
    ply = folder / "a.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\n"
                    b"property float y\nproperty float z\nend_header\n" % n + pts.tobytes())
    pcd = folder / "a.pcd"
    pcd.write_text(f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
                   f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n"
                   + "".join(f"{x} {y} {z}\n" for x, y, z in pts))
    xyz = folder / "a.xyz"
    xyz.write_text("".join(f"{x} {y} {z}\n" for x, y, z in pts))
    npy, npz = folder / "a.npy", folder / "a.npz"
    np.save(npy, pts)
    np.savez(npz, points=pts)
    rgbd = folder / "rgbd"
    rgbd.mkdir()
    Image.fromarray(np.full((n // 50, 50), 1500, np.uint16)).save(rgbd / "depth.png")
    (rgbd / "intrinsics.json").write_text(json.dumps({"fx": 50, "fy": 50, "cx": 25, "cy": n // 100}))
    return [ply, pcd, xyz, npy, npz, rgbd]


def test_point_budget_is_exact_in_every_format(tmp_path):
    from fallrisk_jax.perception.io import load_input

    for f in _cloud_files(tmp_path):
        assert len(load_input(f, max_points=2000)) > 0, f  # exactly at the limit: read
        with pytest.raises(InputError, match=r"2,000 points exceed input\.max_points = 1,999") as e:
            load_input(f, max_points=1999)
        msg = str(e.value)
        assert "\n" not in msg and "downsample" in msg and "crop" in msg, msg


def test_point_budget_comes_from_the_header_not_the_data(tmp_path, monkeypatch):
    """A PLY of 50M points is refused by the budget from its header alone: the reader that would allocate
    them (Open3D) is never called."""
    from fallrisk_jax.config import load_config as lc
    from fallrisk_jax.perception import io as fio

    n = 50_000_000
    f = tmp_path / "huge.ply"  # 600 MB of points, sparse on disk: the size checks see them, no disk is used
    with open(f, "wb") as fh:
        fh.write(b"ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty float x\n"
                 b"property float y\nproperty float z\nend_header\n" % n)
        fh.truncate(fh.tell() + 12 * n)

    def never(*a, **k):
        raise AssertionError("the data was read before the budget check")

    monkeypatch.setattr(fio, "_o3d_cloud", never)
    with pytest.raises(InputError, match=r"50,000,000 points exceed input\.max_points = 40,000,000"):
        fio.load_input(f, max_points=lc(None, {}).input.max_points)


def test_cli_point_budget_one_line_exit_2_nothing_written(tmp_path, capsys):
    from fallrisk_jax.cli import main

    ply = _cloud_files(tmp_path / "in")[0]
    out = tmp_path / "out"
    assert main(["score", str(ply), "--out", str(out), "--set", "input.max_points=1000"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "input.max_points = 1,000" in err
    assert not out.exists() or not any(out.iterdir())

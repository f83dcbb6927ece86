"""Resource guards: a voxel grid past ``grid.max_cells`` is refused before anything is allocated, with one
error line naming the setting to change; normal rooms and large scanned rooms stay within the default."""
import json
import math
import time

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

"""Perception settings from the run config: ``[perception]`` / ``--set perception.key=value`` reach the
stages, the ``[material]`` reaches scanned objects, the TOML section round-trips, bad keys and values are
one-line errors."""
import dataclasses

import numpy as np
import pytest

from fallrisk_jax.cli import main
from fallrisk_jax.config import load_config
from fallrisk_jax.errors import InputError
from fallrisk_jax.inputs import read_input
from fallrisk_jax.perception import PerceptionConfig
from tests.test_perception import _box_surface, _synthetic

CUBE_C, CUBE_S = (-0.35, 0.25, 0.72 + 0.03), (0.06, 0.06, 0.06)  # a 6 cm cube on the table top
UP = {"perception.up_hint": "0,0,1"}  # a .npy cloud has no frame; the scene is z up


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """The synthetic room (a table with two boxes, a box on the floor) and a 6 cm cube on the table, .npy."""
    pts, boxes = _synthetic()
    cube = _box_surface(CUBE_C, CUBE_S)
    cube = cube[cube[:, 2] > 0.72 + 1e-3]
    path = tmp_path_factory.mktemp("scan") / "room.npy"
    np.save(path, np.concatenate([pts, cube]))
    return path, boxes, len(np.unique(np.floor(cube / 0.01), axis=0))


def _near(spec, c, tol=0.03):
    """Objects whose centre of mass (input frame) is within ``tol`` of ``c`` in xy."""
    return [o for o in spec.objects
            if np.linalg.norm(spec.to_input(np.array(o.com))[0][:2] - np.array(c[:2])) < tol]


def test_min_object_points_from_the_config_drops_the_small_cube(scan):
    """Default settings find the cube and the three boxes; a minimum cluster size above the cube's point count
    (twice its ~170 voxels of 1 cm) and below the boxes' (the smallest, 16 x 12 x 8 cm: ~620) drops the cube
    and only the cube."""
    path, boxes, cube_voxels = scan
    spec, *_ = read_input(path, load_config(None, UP))
    assert len(_near(spec, CUBE_C)) == 1, [o.com for o in spec.objects]
    for c, _ in boxes.values():
        assert len(_near(spec, c)) == 1, c
    n_min = 2 * cube_voxels  # well above the cube's voxels, still well under the smallest box's
    assert n_min < 400
    spec2, *_ = read_input(path, load_config(None, {**UP, "perception.min_object_points": str(n_min)}))
    assert _near(spec2, CUBE_C) == [], [o.com for o in spec2.objects]
    for c, _ in boxes.values():
        assert len(_near(spec2, c)) == 1, c


def test_up_hint_forces_the_up_direction(scan):
    path, _, _ = scan
    spec, *_ = read_input(path, load_config(None, {"perception.up_hint": "0,0,2"}))
    assert spec.info["up"] == [0.0, 0.0, 1.0]


def test_material_reaches_scanned_objects_and_the_floor(scan):
    """``material.friction`` and ``material.density_kg_m3`` are the scanned objects' (box and ball completion)
    and the floor's; the defaults are the paper's 0.6 and 700 kg/m^3."""
    path, _, _ = scan
    spec, *_ = read_input(path, load_config(None, UP))
    assert spec.objects and all(o.friction == 0.6 and o.density == 700.0 for o in spec.objects)
    spec2, *_ = read_input(path, load_config(None, {**UP, "material.friction": "0.35",
                                                    "material.density_kg_m3": "450"}))
    assert [o.name for o in spec2.objects] == [o.name for o in spec.objects]
    assert all(o.friction == 0.35 and o.density == 450.0 for o in spec2.objects)
    assert spec2.floor_friction == 0.35
    assert [s.friction for s in spec2.surfaces if s.id == "floor"] == [0.35]
    # the same geometry: only the material changed
    for a, b in zip(spec.objects, spec2.objects, strict=True):
        assert (a.com, a.size, a.volume, a.support) == (b.com, b.size, b.volume, b.support)


def test_perception_toml_section_round_trips(tmp_path):
    """Every PerceptionConfig field written to a TOML ``[perception]`` section (some changed) loads back."""
    changed = dataclasses.replace(PerceptionConfig(), min_object_points=40, cluster_radius=0.03,
                                  up_hint="0,0,1", ball_height_max=1.2)

    def toml(v):
        return f'"{v}"' if isinstance(v, str) else repr(v)

    text = "[perception]\n" + "".join(f"{k} = {toml(v)}\n" for k, v in dataclasses.asdict(changed).items())
    (tmp_path / "p.toml").write_text(text)
    cfg = load_config(tmp_path / "p.toml")
    assert cfg.perception == changed
    sets = {"perception.min_object_points": "40", "perception.cluster_radius": "0.03",
            "perception.up_hint": "0,0,1", "perception.ball_height_max": "1.2"}
    assert load_config(None, sets).perception == changed


@pytest.mark.parametrize("key, value, match", [
    ("perception.no_such_key", "1", "unknown config key 'perception.no_such_key'"),
    ("perception.voxel", "0", "perception.voxel must be > 0"),
    ("perception.min_object_points", "many", "perception.min_object_points"),
    ("perception.up_hint", "0,0", "perception.up_hint must be auto or three numbers"),
    ("perception.ball_width_min", "2", "perception.ball_width_min must be <= perception.ball_width_max"),
])
def test_bad_perception_settings_are_one_line_input_errors(key, value, match):
    with pytest.raises(InputError, match=match) as e:
        load_config(None, {key: value})
    assert "\n" not in str(e.value)


def test_cli_bad_perception_key_exits_2_and_writes_nothing(scan, tmp_path, capsys):
    path, _, _ = scan
    out = tmp_path / "out"
    assert main(["score", str(path), "--out", str(out), "--set", "perception.min_pts=3", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown config key 'perception.min_pts'"), err
    assert not out.exists()

"""Primitive scene JSON -> SceneSpec: geometry conventions and one-line errors."""
import math

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.scene.spec import load_scene_json, parse_scene

from .helpers import box, cup, scene_dict


def test_object_rests_on_its_support_in_the_support_frame():
    d = scene_dict([cup(at=(0.3, 0.1))],
                   furniture=[{"name": "table", "type": "table", "pos": [1.0, 2.0], "yaw_deg": 90,
                               "size": [1.2, 0.8], "height": 0.7}])
    spec = parse_scene(d)
    o = spec.objects[0]
    # support frame turned by 90 deg: local +x is world +y
    assert o.center == pytest.approx((1.0 - 0.1, 2.0 + 0.3, 0.7 + 0.05))
    assert o.volume == pytest.approx(math.pi * 0.04 ** 2 * 0.1)


def test_stack_and_shelf_boards():
    d = scene_dict([box("book", [0.2, 0.3, 0.04], support="shelf/1"), cup(support="book")],
                   furniture=[{"name": "shelf", "type": "shelf", "pos": [0, 0], "size": [0.8, 0.3, 1.5],
                               "boards": [0.05, 0.5, 1.0, 1.5], "back": True}])
    spec = parse_scene(d)
    book, c = spec.objects
    assert book.center[2] == pytest.approx(0.5 + 0.02)
    assert c.center[2] == pytest.approx(0.54 + 0.05)
    board = spec.surface("shelf/1")
    # front (-y) open, sides and back are walls below the top; the top board is open all round
    assert board.blocked.tolist() == [False, True, True, True]
    assert spec.surface("shelf/3").blocked.tolist() == [False, False, False, False]
    assert spec.surface("book").on_object


def test_dev_scene_matches_the_oracle_settled_poses(shared_data):
    import json

    spec = load_scene_json(shared_data / "oracle_dev/scenes/scene_00.json")
    views = json.loads((shared_data / "oracle_dev/scans/scene_00_views.json").read_text())
    for o in spec.objects:
        pos = views["settled_poses"][o.name]["pos"]
        assert np.allclose(o.center, pos, atol=3e-3), o.name


def test_object_yaw_is_in_the_support_frame(shared_data):
    import json

    # scene_01 has boxes on furniture turned by 95-180 deg: the settled yaw is the sum
    spec = load_scene_json(shared_data / "oracle_dev/scenes/scene_01.json")
    views = json.loads((shared_data / "oracle_dev/scans/scene_01_views.json").read_text())
    for o in spec.objects:
        if o.shape != "box":
            continue
        xm = views["settled_poses"][o.name]["xmat"]
        settled = math.atan2(xm[3], xm[0])
        diff = (o.yaw - settled + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < math.radians(2), o.name


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["objects"][0].update(support="nowhere"), "does not exist"),
    (lambda d: d["objects"][0].update(radius=-0.1), "must be > 0"),
    (lambda d: d["objects"][0].update(height=float("nan")), "finite"),
    (lambda d: d["objects"][0].update(shape="blob"), "unknown shape"),
    (lambda d: d["objects"].append(dict(d["objects"][0])), "used twice"),
    (lambda d: d["furniture"][0].update(type="sofa"), "unknown type"),
    (lambda d: d["objects"][0].update(support="cup"), "cycle"),
])
def test_bad_scenes_give_one_line_errors(mutate, needle):
    d = scene_dict([cup()])
    mutate(d)
    with pytest.raises(InputError) as e:
        parse_scene(d)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_a_sphere_rests_on_its_support_and_holds_nothing():
    d = scene_dict([{"name": "globe", "shape": "sphere", "radius": 0.2, "support": "table", "at": [0.1, 0]}])
    o = parse_scene(d).objects[0]
    assert o.shape == "sphere" and o.size == (0.4, 0.4, 0.4)
    assert o.center == pytest.approx((0.1, 0.0, 0.75 + 0.2)) and o.com == o.center
    assert o.volume == pytest.approx(4 / 3 * math.pi * 0.2 ** 3) and o.cd == pytest.approx(0.47)
    d["objects"].append(cup("on_top", support="globe"))
    with pytest.raises(InputError) as e:
        parse_scene(d)
    assert "a sphere" in str(e.value) and "\n" not in str(e.value)


def test_material_defaults_come_from_the_config():
    """Objects and the floor without their own density / friction take the config's material defaults (the
    one source); a scene's "defaults" or the loader's material values override them."""
    from fallrisk_jax.config import Config

    mat = Config().material
    spec = parse_scene(scene_dict([cup("c"), box("b", [0.1, 0.1, 0.1], at=(0.3, 0.0), friction=0.3)]))
    c, b = spec.objects
    assert (c.density, c.friction, b.friction) == (mat.density_kg_m3, mat.friction, 0.3)
    assert spec.floor_friction == mat.friction == spec.surface("floor").friction
    assert c.base_mass == pytest.approx(mat.density_kg_m3 * math.pi * 0.04 ** 2 * 0.1)
    spec = parse_scene(scene_dict([cup("c")]), material_density=250.0, material_friction=0.9)
    assert (spec.objects[0].density, spec.objects[0].friction, spec.floor_friction) == (250.0, 0.9, 0.9)
    spec = parse_scene(scene_dict([cup("c", mass=0.4)], defaults={"density": 100.0}), material_density=250.0)
    assert spec.objects[0].density == 100.0 and spec.objects[0].base_mass == 0.4


def test_an_object_that_does_not_touch_its_support_is_refused():
    """Its "at" is an offset in the support's frame; one beyond the top by more than the object's own reach
    (room coordinates given by mistake) floats in the air and is refused; one that overhangs is accepted."""
    table = [{"name": "table", "type": "table", "pos": [1.0, 2.0], "yaw_deg": 0, "size": [1.2, 0.8],
              "height": 0.7}]
    over = parse_scene(scene_dict([cup(at=(0.62, 0.0))], furniture=table))  # centre 2 cm beyond, r 4 cm
    assert over.objects[0].center[0] == pytest.approx(1.62)
    with pytest.raises(InputError, match=r"'cup' at \(0.65, 0.0\) does not touch its support 'table'.*"
                                         r"x 0.4..1.6, y 1.6..2.4"):
        parse_scene(scene_dict([cup(at=(0.65, 0.0))], furniture=table))  # 5 cm beyond: nothing touches
    with pytest.raises(InputError, match="'top' .*does not touch its support 'base'"):  # on an object
        parse_scene(scene_dict([box("base", [0.2, 0.2, 0.1]), box("top", [0.1, 0.1, 0.1], at=(0.3, 0),
                                                                  support="base")]))

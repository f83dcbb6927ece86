"""Ranking / pair / judgment loaders: good files parse, each kind of bad file gives a one-line InputError."""
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting.rankings import (
    Pair,
    load_choices,
    load_judgments,
    load_pairs,
    load_rankings,
    rankings_to_pairs,
    scenes_index,
)
from fallrisk_jax.scene.spec import parse_scene

SCENES = {"s1": ["cup", "vase", "book"], "s2": ["box", "bottle"]}


def write(tmp_path, text, name="f.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def one_line_error(fn, *a, match):
    with pytest.raises(InputError, match=match) as e:
        fn(*a)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_rankings_parse_and_expand(tmp_path):
    p = write(tmp_path, "participant,scene,order\np1,s1,vase>cup>book\np2,s1, cup > vase\np1,s2,bottle>box\n")
    r = load_rankings(p, SCENES)
    assert [x.order for x in r] == [("vase", "cup", "book"), ("cup", "vase"), ("bottle", "box")]
    pairs = rankings_to_pairs(r)
    assert Pair("p1", "s1", "vase", "cup") in pairs and Pair("p1", "s1", "cup", "book") in pairs
    assert Pair("p1", "s1", "vase", "book") in pairs
    assert len(pairs) == 3 + 1 + 1
    assert load_choices(p, SCENES) == pairs


def test_pairs_parse(tmp_path):
    p = write(tmp_path, "participant,scene,a,b,winner\np1,s1,cup,vase,vase\np1,s2,box,bottle,box\n")
    assert load_pairs(p, SCENES) == [Pair("p1", "s1", "vase", "cup"), Pair("p1", "s2", "box", "bottle")]
    assert load_choices(p, SCENES) == load_pairs(p, SCENES)


@pytest.mark.parametrize("body,match", [
    ("p1,s9,cup>vase\n", "unknown scene 's9'"),
    ("p1,s1,cup>plate\n", "has no object 'plate'"),
    ("p1,s2,cup>box\n", "has no object 'cup'"),
    ("p1,s1,cup=vase>book\n", "tie"),
    ("p1,s1,cup>vase>cup\n", "more than once"),
    ("p1,s1,cup\n", "ranks only 1 object"),
    ("p1,s1,cup>vase\np1,s1,vase>cup\n", "second ranking"),
])
def test_ranking_errors(tmp_path, body, match):
    p = write(tmp_path, "participant,scene,order\n" + body)
    msg = one_line_error(load_rankings, p, SCENES, match=match)
    assert str(p) in msg


@pytest.mark.parametrize("body,match", [
    ("p1,s1,cup,plate,cup\n", "no object 'plate'"),
    ("p1,s1,cup,vase,tie\n", "ties are not allowed"),
    ("p1,s1,cup,vase,\n", "ties are not allowed"),
    ("p1,s1,cup,cup,cup\n", "with itself"),
    ("p1,s1,cup,vase,book\n", "neither"),
    ("p1,s3,cup,vase,cup\n", "unknown scene"),
])
def test_pair_errors(tmp_path, body, match):
    p = write(tmp_path, "participant,scene,a,b,winner\n" + body)
    one_line_error(load_pairs, p, SCENES, match=match)


@pytest.mark.parametrize("text,match", [
    ("", "empty"),
    ("\n\n", "empty"),
    ("participant,scene,order\n", "no data rows"),
    ("who,what\np1,s1\n", "header lacks"),
])
def test_empty_or_headerless(tmp_path, text, match):
    p = write(tmp_path, text)
    one_line_error(load_rankings, p, SCENES, match=match)


def test_missing_file(tmp_path):
    one_line_error(load_rankings, tmp_path / "nope.csv", SCENES, match="no such file")
    one_line_error(load_choices, tmp_path / "nope.csv", SCENES, match="no such file")


def test_choices_unknown_header(tmp_path):
    p = write(tmp_path, "x,y\n1,2\n")
    one_line_error(load_choices, p, SCENES, match="neither")


def test_judgments(tmp_path):
    p = write(tmp_path, "scene,object,p_yes,n_raters\ns1,cup,0.25,86\ns2,,1.0,10\n")
    j = load_judgments(p, SCENES)
    assert (j[0].object, j[0].p_yes, j[0].n_raters) == ("cup", 0.25, 86)
    assert j[1].object is None
    for body, match in [("s1,cup,1.5,10\n", "outside"), ("s1,cup,x,10\n", "not a number"),
                        ("s1,cup,0.5,0\n", "whole number"), ("s1,cup,0.5,2.5\n", "whole number"),
                        ("s1,plate,0.5,3\n", "no object"),
                        ("s1,cup,0.5,3\ns1,cup,0.2,3\n", "second judgment")]:
        one_line_error(load_judgments, write(tmp_path, "scene,object,p_yes,n_raters\n" + body), SCENES,
                       match=match)


def test_scenes_index_from_specs(tmp_path):
    spec = parse_scene({"name": "k",
                        "furniture": [{"name": "t", "type": "table", "pos": [0, 0], "size": [1, 1]}],
                        "objects": [{"name": "cup", "shape": "cylinder", "radius": 0.04, "height": 0.1,
                                     "support": "t"}]})
    idx = scenes_index([spec])
    assert idx == {"k": ["cup"]}
    p = write(tmp_path, "participant,scene,order\np1,k,cup>t\n")
    one_line_error(load_rankings, p, idx, match="has no object 't'")


def test_calib_rankings_recipe_loads_and_fits(tmp_path):
    """calib/rankings_demo (the README's worked example): its scenes parse, every ranking names their objects,
    and `fallrisk fit` on it writes params.json with the fitted leaves inside their bounds."""
    import json
    from pathlib import Path

    from fallrisk_jax.commands.fit import fit_main
    from fallrisk_jax.engine.params import BOUNDS
    from fallrisk_jax.scene.spec import load_scene_json

    demo = Path(__file__).resolve().parents[1] / "calib" / "rankings_demo"
    specs = [load_scene_json(f) for f in sorted(demo.glob("*.json"))]
    assert [s.name for s in specs] == ["kitchen", "shelf"]
    pairs = load_choices(demo / "rankings.csv", scenes_index(specs))
    # 6 rankings of 4 objects (6 pairs each) and 4 of 3 (3 pairs each)
    assert len(pairs) == 6 * 6 + 4 * 3
    assert {p.scene for p in pairs} == {"kitchen", "shelf"}
    out = tmp_path / "params.json"
    assert fit_main([str(demo / "rankings.csv"), "--field", "wind", "--fit", "friction_scale,wind_speed_ms",
                     "--steps", "3", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["fitted"] == ["friction_scale", "wind_speed_ms"] and d["fields"] == ["wind"]
    for n in d["fitted"]:
        assert BOUNDS[n][0] <= d["params"][n] <= BOUNDS[n][1]

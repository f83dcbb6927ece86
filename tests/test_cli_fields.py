"""One --field syntax everywhere (field[:key=value], comma lists, variants as columns, validator aliases), and
fit / sensitivity resolving plugin fields and fitting only what the chosen fields read."""

import json

import pytest

from fallrisk_jax.cli import main

from .helpers import box, cup, scene_dict

# at the default 0.3 g nothing moves; at 0.5 g the tall bottle near the edge is flagged; wind 12 m/s flags it
ROOM = scene_dict(
    [
        cup("bottle", (0.55, 0.0), r=0.03, h=0.3),
        cup("mug", (0.0, 0.0)),
        box("book", (0.2, 0.15, 0.05), (-0.3, 0.1)),
    ]
)


def room_file(tmp_path):
    p = tmp_path / "room.json"
    p.write_text(json.dumps(ROOM))
    return p


room = pytest.fixture(room_file, name="room")


def _score(path, out, *extra):
    rc = main(["score", str(path), "--out", str(out), "--quiet", *extra])
    assert rc == 0
    return {o["id"]: o for o in json.loads((out / "risk.json").read_text())["objects"]}


def test_field_settings_equal_config_overrides_and_variants_are_columns(tmp_path, room, capsys):
    by_set = _score(room, tmp_path / "a", "--field", "earthquake", "--set", "earthquake.pga_g=0.5")
    by_field = _score(room, tmp_path / "b", "--field", "earthquake:pga_g=0.5")
    alias = _score(room, tmp_path / "c", "--field", "earthquake_0.5g")
    for name, o in by_set.items():
        assert by_field[name]["p_fall"]["earthquake"] == pytest.approx(o["p_fall"]["earthquake"], abs=1e-6)
        assert alias[name]["p_fall"] == by_field[name]["p_fall"]
    r = json.loads((tmp_path / "b" / "risk.json").read_text())
    assert r["params"]["pga_g"] == pytest.approx(0.5, rel=1e-5)
    # two strengths of one field in one call: one column each, each equal to its own run
    capsys.readouterr()
    spec = "earthquake:pga_g=0.3,earthquake:pga_g=0.5,wind:speed_ms=12"
    assert main(["score", str(room), "--out", str(tmp_path / "d"), "--field", spec]) == 0
    head = capsys.readouterr().out.splitlines()[1].split()
    assert head[4:] == [
        "earthquake:pga_g=0.3",
        "p",
        "risk_J",
        "earthquake:pga_g=0.5",
        "p",
        "risk_J",
        "wind",
        "p",
        "risk_J",
    ]
    both = {o["id"]: o for o in json.loads((tmp_path / "d" / "risk.json").read_text())["objects"]}
    lo = _score(room, tmp_path / "e", "--field", "earthquake")
    wind = _score(room, tmp_path / "f", "--field", "wind")
    for name in ROOM_NAMES:
        p = both[name]["p_fall"]
        assert set(p) == {"earthquake:pga_g=0.3", "earthquake:pga_g=0.5", "wind"}
        assert p["earthquake:pga_g=0.3"] == pytest.approx(lo[name]["p_fall"]["earthquake"], abs=1e-6)
        assert p["earthquake:pga_g=0.5"] == pytest.approx(by_set[name]["p_fall"]["earthquake"], abs=1e-6)
        assert p["wind"] == pytest.approx(wind[name]["p_fall"]["wind"], abs=1e-6)
    assert (
        both["bottle"]["flagged"]["earthquake:pga_g=0.5"]
        and not both["bottle"]["flagged"]["earthquake:pga_g=0.3"]
    )


ROOM_NAMES = [o["name"] for o in ROOM["objects"]]


@pytest.mark.parametrize(
    "spec,needle",
    [
        ("lava", "unknown field 'lava'"),
        ("earthquake:pga=0.5", "no setting 'pga'"),
        ("earthquake:pga_g", "expected field:key=value"),
        ("earthquake:pga_g=abc", "cannot use 'abc'"),
        ("earthquake:pga_g=-1", "must be > 0"),
        (",", "name at least one field"),
        ("wind,wind", "named twice"),
        ("all:pga_g=0.5", "all takes no settings"),
    ],
)
def test_bad_field_spec_is_one_line(tmp_path, room, capsys, spec, needle):
    assert main(["score", str(room), "--out", str(tmp_path / "o"), "--field", spec]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.fixture
def fit_data(tmp_path):
    sd = tmp_path / "scenes"
    sd.mkdir()
    d = dict(ROOM, name="s0")
    (sd / "s0.json").write_text(json.dumps(d))
    (sd / "j.csv").write_text(
        "scene,object,p_yes,n_raters\ns0,bottle,0.8,10\ns0,mug,0.1,10\ns0,book,0.3,10\n"
    )
    return sd / "j.csv"


def test_fit_default_set_is_what_the_field_reads(tmp_path, fit_data, capsys):
    out = tmp_path / "o" / "params.json"
    assert (
        main(
            [
                "fit",
                str(fit_data),
                "--field",
                "earthquake",
                "--steps",
                "2",
                "--method",
                "adam",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    assert d["fitted"] == ["friction_scale"]  # the earthquake field never reads motion_scale
    assert d["params"]["motion_scale"] == pytest.approx(1.0, rel=1e-5)
    capsys.readouterr()
    # a fitted parameter that no chosen field reads is refused, naming what they read
    assert (
        main(
            [
                "fit",
                str(fit_data),
                "--field",
                "earthquake",
                "--fit",
                "friction_scale,motion_scale",
                "--out",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --fit motion_scale: no chosen field") and "pga_g" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "x.json").exists()


def test_fit_and_sensitivity_take_plugin_fields(tmp_path, fit_data, room, capsys):
    # the human field registers on first use: fit resolves it and reads its parameters (it reads
    # motion_scale, not the earthquake's pga_g)
    assert (
        main(
            [
                "fit",
                str(fit_data),
                "--field",
                "human",
                "--fit",
                "pga_g",
                "--out",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "unknown field" not in err and "no chosen field (human) reads it" in err and "motion_scale" in err
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps(scene_dict([])))
    assert (
        main(["sensitivity", str(empty), "--field", "human:motion_scale=1.5"]) == 2
    )  # past the field, to the scene
    err = capsys.readouterr().err
    assert "unknown field" not in err and "no objects" in err


def test_params_read_matches_the_gradient():
    """The structural read set (jaxpr dead-code elimination) against jax.grad at a point where p_fall is
    mid-range: every leaf outside it has an exactly zero gradient, pga_g inside it does not."""
    import jax
    import jax.numpy as jnp

    from fallrisk_jax.commands.fieldspec import params_read
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import PHYSICAL, from_physical, init_params
    from fallrisk_jax.engine.pipeline import score
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene

    cfg = load_config()
    scene = build_scene(parse_scene(ROOM), cfg)
    params = from_physical({"pga_g": 0.5}, base=init_params(cfg))
    read = params_read(scene, params, cfg, ("earthquake",))
    assert {"pga_g", "friction_scale"} <= read and not read & {
        "motion_scale",
        "wind_speed_ms",
        "hand_mass_kg",
    }
    g = jax.jit(jax.grad(lambda p: jnp.sum(score(scene, p, cfg, ("earthquake",))["earthquake"].p_fall)))(
        params)
    for name, (leaf, _, _) in PHYSICAL.items():
        if name not in read:
            assert float(getattr(g, leaf)) == 0.0, name
    assert abs(float(g.log_pga_g)) > 1e-3  # (friction's is 0 here: the bottle tips before it slides, which is
    # why the read set is structural and not a gradient that happens to be 0)

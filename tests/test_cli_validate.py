"""fallrisk validate through argparse: options before the scene, the --field syntax and its validator aliases,
the same loader as score, and bad input as one line (no traceback)."""

import json

import pytest

from fallrisk_jax.cli import main

from .helpers import cup, scene_dict

pytest.importorskip("mujoco")

ONE = scene_dict([cup("bottle", (0.55, 0.0), r=0.03, h=0.3)])


@pytest.fixture
def scene(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(ONE))
    return p


def test_field_before_scene_alias_and_syntax_agree(tmp_path, scene, capsys):
    base = ["--trials", "2", "--workers", "1", "--no-progress"]
    assert (
        main(["validate", "--field", "earthquake_0.5g", str(scene), *base, "--out", str(tmp_path / "a")]) == 0
    )
    out = capsys.readouterr().out
    assert "field=earthquake_0.5g" in out
    a = json.loads((tmp_path / "a" / "sim_earthquake_0.5g.json").read_text())
    assert (
        main(["validate", str(scene), "--field", "earthquake:pga_g=0.5", *base, "--out", str(tmp_path / "b")])
        == 0
    )
    b = json.loads((tmp_path / "b" / "sim_earthquake_0.5g.json").read_text())
    assert a["objects"] == b["objects"]  # same seed, same field
    # the model column is the engine at the same strength as `score --field earthquake:pga_g=0.5`
    assert (
        main(
            ["score", str(scene), "--out", str(tmp_path / "s"), "--field", "earthquake:pga_g=0.5", "--quiet"]
        )
        == 0
    )
    r = json.loads((tmp_path / "s" / "risk.json").read_text())
    assert b["objects"]["bottle"]["model_p_fall"] == pytest.approx(
        r["objects"][0]["p_fall"]["earthquake"], abs=1e-5
    )


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--truth", "{tmp}/missing.json"], "--truth"),
        (["--truth", "{tmp}/s.json"], "no 'fields'"),
        (["--trials", "0"], "--trials"),
        (["--trials", "many"], "invalid int value"),
        (["--field", "lava"], "unknown field 'lava'"),
        (["--field", "earthquake,wind"], "one field per run"),
        (["--field", "human_x100_derived"], "derived from human"),
    ],
)
def test_bad_input_one_line(tmp_path, scene, capsys, extra, needle):
    argv = [
        "validate",
        str(scene),
        "--field",
        "earthquake_0.5g",
        "--trials",
        "2",
        "--workers",
        "1",
        *[e.format(tmp=tmp_path) for e in extra],
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and needle in err and len(err.splitlines()) == 1, err


@pytest.mark.slow  # perception of a 20k-point scan, then MuJoCo
def test_validate_takes_a_scan_like_score(tmp_path, capsys):
    import numpy as np

    from .test_perception import _synthetic

    pts, _ = _synthetic()
    pts = pts[np.random.default_rng(0).choice(len(pts), 40000, replace=False)]
    np.save(tmp_path / "scan.npy", pts)
    assert (
        main(
            [
                "score",
                str(tmp_path / "scan.npy"),
                "--out",
                str(tmp_path / "s"),
                "--field",
                "wind:speed_ms=12",
                "--quiet",
            ]
        )
        == 0
    )
    r = json.loads((tmp_path / "s" / "risk.json").read_text())
    assert (
        main(
            [
                "validate",
                str(tmp_path / "scan.npy"),
                "--field",
                "wind_12",
                "--trials",
                "1",
                "--workers",
                "1",
                "--no-progress",
                "--out",
                str(tmp_path / "v"),
            ]
        )
        == 0
    )
    v = json.loads((tmp_path / "v" / "sim_wind_12.json").read_text())
    assert set(v["objects"]) == {o["id"] for o in r["objects"]} and len(v["objects"]) == 3
    for o in r["objects"]:
        assert v["objects"][o["id"]]["model_p_fall"] == pytest.approx(o["p_fall"]["wind"], abs=1e-5)

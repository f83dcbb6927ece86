"""fallrisk validate through argparse: options before the scene, the --field syntax and its validator aliases,
the same loader as score, and bad input as one line (no traceback)."""

import json

import numpy as np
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


def _truth_doc(field, ps):
    return {"fields": {field: {n: {"p_fall": p, "ci95": [max(0.0, p - 0.05), min(1.0, p + 0.05)],
                                   "p_topple": 0.0} for n, p in ps.items()}}}


def test_calibration_against_stored_truth(tmp_path, capsys):
    """Two scenes in a folder, their truth files in another: the JSON holds every object with the engine's
    p_fall (as `score` gives it) and the stored one, the bins count them all, the Brier score is their mean
    squared difference, and the decomposition adds up to it; the PNG is written."""
    scenes, truth = tmp_path / "scenes", tmp_path / "truth"
    scenes.mkdir()
    truth.mkdir()
    two = scene_dict([cup("bottle", (0.55, 0.0), r=0.03, h=0.3), cup("mug", (0.0, 0.0))])
    (scenes / "a.json").write_text(json.dumps(ONE))
    (scenes / "b.json").write_text(json.dumps(two))
    (truth / "a.json").write_text(json.dumps(_truth_doc("wind_12", {"bottle": 0.6})))
    (truth / "b.json").write_text(json.dumps(_truth_doc("wind_12", {"bottle": 0.4, "mug": 0.0})))
    out = tmp_path / "out"
    argv = ["validate", "--calibration", str(scenes), "--field", "wind:speed_ms=12", "--truth", str(truth),
            "--bins", "5", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "3 objects in 2 scenes" in printed and "Brier" in printed
    doc = json.loads((out / "calibration_wind_12.json").read_text())
    assert (out / "reliability_wind_12.png").stat().st_size > 1000
    rows = {(r["file"], r["object"]): r for r in doc["objects"]}
    assert {k: r["p_sim"] for k, r in rows.items()} == {("a.json", "bottle"): 0.6, ("b.json", "bottle"): 0.4,
                                                        ("b.json", "mug"): 0.0}
    assert sum(b["count"] for b in doc["bins"]) == 3 and len(doc["bins"]) == 5
    f = np.array([r["p_model"] for r in doc["objects"]])
    o = np.array([r["p_sim"] for r in doc["objects"]])
    assert doc["brier"] == pytest.approx(float(((f - o) ** 2).mean()), abs=1e-6)
    parts = doc["reliability"] - doc["resolution"] + doc["uncertainty"]
    assert doc["brier"] == pytest.approx(parts + doc["within_bin_variance"] - doc["within_bin_covariance"],
                                         abs=1e-6)
    # --truth auto finds the same files (scenes/ and truth/ side by side)
    argv[argv.index(str(truth))] = "auto"
    argv[-1] = str(tmp_path / "auto")
    assert main(argv) == 0
    auto = json.loads((tmp_path / "auto" / "calibration_wind_12.json").read_text())
    assert auto["objects"] == doc["objects"] and auto["brier"] == doc["brier"]
    # the engine's column is the score path's p_fall (scene b scored alone)
    assert main(["score", str(scenes / "b.json"), "--out", str(tmp_path / "s"), "--field", "wind:speed_ms=12",
                 "--quiet"]) == 0
    r = json.loads((tmp_path / "s" / "risk.json").read_text())
    for ob in r["objects"]:
        assert rows[("b.json", ob["id"])]["p_model"] == pytest.approx(ob["p_fall"]["wind"], abs=1e-5)


def test_calibration_simulates_without_truth(tmp_path, capsys):
    """Without --truth the simulated P is the validator's, at the given trials and seed."""
    from fallrisk_jax.scene.spec import parse_scene
    from fallrisk_jax.validate.sim import simulate

    p = tmp_path / "s.json"
    p.write_text(json.dumps(ONE))
    out = tmp_path / "out"
    assert main(["validate", "--calibration", str(p), "--field", "earthquake_0.7g", "--trials", "3",
                 "--workers", "1", "--no-progress", "--binning", "quantile", "--out", str(out)]) == 0
    doc = json.loads((out / "calibration_earthquake_0.7g.json").read_text())
    ref = simulate(parse_scene(ONE), "earthquake_0.7g", 3, 0, workers=1, progress=False)
    (r,) = doc["objects"]
    assert (r["object"], r["trials"]) == ("bottle", 3)
    assert r["p_sim"] == pytest.approx(ref["bottle"][0], abs=1e-6)
    assert doc["binning"] == "quantile" and "validator, 3 trials" in doc["source"]


def test_a_fixed_wind_direction_reaches_the_simulator():
    """A config wind.direction_deg fixes the simulated heading too (+- wind.jitter_deg, as the note's
    "given direction +- 15 deg"); without one the simulated direction is uniform."""
    from fallrisk_jax.commands.validate import sim_field
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.validate.quake import parse_field

    cfg = load_config(None, {"wind.direction_deg": 90.0})
    name, extra = sim_field("wind", init_params(cfg), cfg)
    assert name == "wind_12" and extra == {"direction_deg": 90.0, "jitter_deg": 15.0}
    assert parse_field(name, **extra).params["direction_deg"] == 90.0
    cfg = load_config()
    assert sim_field("wind", init_params(cfg), cfg) == ("wind_12", {})
    assert parse_field("wind_12").params["direction_deg"] is None

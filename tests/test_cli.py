"""The CLI contract: risk.json schema, batches, demo, and bad input (one line, exit 2, no partial output)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from fallrisk_jax.cli import demo_scene_path, main

from .conftest import need_shared
from .helpers import SHAPES, cup, scene_dict

KEYS = {"id", "centroid", "extent", "support", "mass_kg", "p_fall", "risk_J", "flagged"}


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def test_score_dev_scene_all_fields_schema(tmp_path, capsys):
    scene = need_shared("oracle_dev/scenes/scene_00.json")
    out = tmp_path / "out"
    assert main(["score", str(scene), "--out", str(out), "--field", "all"]) == 0
    r = json.loads((out / "risk.json").read_text())
    assert {"scene", "params", "objects"} <= set(r)
    assert len(r["objects"]) == 9
    for o in r["objects"]:
        assert set(o) >= KEYS
        assert len(o["centroid"]) == 3 and len(o["extent"]) == 3
        assert {"earthquake", "wind"} <= set(o["p_fall"]) and set(o["p_fall"]) == set(o["risk_J"])
        assert all(0.0 <= v <= 1.0 for v in o["p_fall"].values())
    assert r["params"]["pga_g"] == pytest.approx(0.3, rel=1e-4)
    table = capsys.readouterr().out
    assert "rank" in table and "vase_2" in table
    # the report holds the engine's numbers: the same scene scored in-process through the public API
    import fallrisk_jax as fr

    cfg = fr.load_config()
    spec = fr.load_scene(scene, cfg)
    ref = fr.score_jit(fr.build_scene(spec, cfg), fr.init_params(cfg), cfg, ("earthquake", "wind"))
    by_id = {o["id"]: o for o in r["objects"]}
    for f in ("earthquake", "wind"):
        for i, o in enumerate(spec.objects):
            for key in ("p_fall", "risk_J"):
                want = float(getattr(ref[f], key)[i])  # the report keeps 6 decimals
                assert by_id[o.name][key][f] == pytest.approx(want, rel=1e-5, abs=5.1e-7), (f, o.name, key)
    assert max(o["p_fall"]["wind"] for o in r["objects"]) > 0.1  # a comparison with something at stake


def test_set_overrides_reach_the_report(tmp_path):
    d = scene_dict([cup("bottle", (0.55, 0.0), r=0.03, h=0.3)])
    f = _write(tmp_path, "s.json", d)
    for pga in ("0.3", "0.7"):
        assert main(["score", str(f), "--out", str(tmp_path / pga), "--field", "earthquake",
                     "--set", f"earthquake.pga_g={pga}", "--quiet"]) == 0
    lo, hi = (json.loads((tmp_path / p / "risk.json").read_text()) for p in ("0.3", "0.7"))
    assert hi["params"]["pga_g"] == pytest.approx(0.7, rel=1e-4)
    assert hi["objects"][0]["p_fall"]["earthquake"] > lo["objects"][0]["p_fall"]["earthquake"]
    assert main(["score", str(f), "--out", str(tmp_path / "w"), "--field", "wind", "--quiet",
                 "--set", "wind.speed_ms=12", "--set", "wind.direction_deg=90"]) == 0


def test_batch_folder_one_report_per_input(tmp_path):
    (tmp_path / "in").mkdir()
    a = _write(tmp_path / "in", "a.json", scene_dict([cup("c", (0.55, 0.35))]))
    _write(tmp_path / "in", "b.json", scene_dict([cup("c", (0.0, 0.0)), cup("d", (0.3, 0.1))]))
    out = tmp_path / "out"
    assert main(["score", str(tmp_path / "in"), "--out", str(out), "--field", "wind", "--quiet"]) == 0
    ra = json.loads((out / "a" / "risk.json").read_text())
    rb = json.loads((out / "b" / "risk.json").read_text())
    assert len(ra["objects"]) == 1 and len(rb["objects"]) == 2
    # batched == alone
    assert main(["score", str(a), "--out", str(tmp_path / "alone"), "--field", "wind", "--quiet"]) == 0
    alone = json.loads((tmp_path / "alone" / "risk.json").read_text())
    assert alone["objects"][0]["p_fall"]["wind"] == pytest.approx(ra["objects"][0]["p_fall"]["wind"],
                                                                  abs=1e-5)
    # one report.html for the batch: an index entry and a ranked table per input, every object named
    page = (out / "report.html").read_text()
    assert page.count('<section id="input-') == 2 and "<h2>a</h2>" in page and "<h2>b</h2>" in page
    assert page.count("<td>c</td>") == 2 and page.count("<td>d</td>") == 1  # one wind table per input
    alone_page = (tmp_path / "alone" / "report.html").read_text()
    assert alone_page.count("<td>c</td>") == 1 and "<td>d</td>" not in alone_page


def test_demo_writes_report_and_figure(tmp_path):
    assert demo_scene_path().exists()
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--field", "wind", "--quiet"]) == 0
    r = json.loads((out / "risk.json").read_text())
    assert len(r["objects"]) == 12 and (out / "risk_top.png").stat().st_size > 10_000


BAD = [
    ("missing.json", None, "no such file"),
    ("scene.xyzzy", "hello", "unknown input type"),
    ("broken.json", "{not json", "not valid JSON"),
    ("schema.json", json.dumps({"furniture": {}, "objects": []}), "must be a list"),
    ("nosupport.json", json.dumps(scene_dict([cup(support="ghost")])), "does not exist"),
    ("negative.json", json.dumps(scene_dict([cup(r=-0.04)])), "must be > 0"),
    ("nan.json", json.dumps(scene_dict([cup()])).replace("0.1,", "NaN,", 1), "finite"),
]


@pytest.mark.parametrize("name,content,needle", BAD, ids=[b[0] for b in BAD])
def test_bad_input_one_line_exit_2_no_output(tmp_path, name, content, needle):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "fallrisk_jax.cli", "score", str(path), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert err.startswith("error:") and needle in err and "Traceback" not in err
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_bad_config_key_and_batch_with_one_bad_input_writes_nothing(tmp_path, capsys):
    good = _write(tmp_path, "good.json", scene_dict([cup()]))
    bad = _write(tmp_path, "bad.json", scene_dict([cup(support="ghost")]))
    out = tmp_path / "out"
    assert main(["score", str(good), str(bad), "--out", str(out)]) == 2
    assert not out.exists()
    assert main(["score", str(good), "--out", str(out), "--set", "wind.sped=3"]) == 2
    assert "unknown config key" in capsys.readouterr().err
    assert main(["score", str(good), "--out", str(out), "--set", "earthquake.pga_g=-1"]) == 2
    assert not out.exists()


def test_report_counts_a_scans_points_per_object():
    """risk.json of a scan carries each object's n_points and seen_fraction from its segmentation."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.perception.segment import Segmentation
    from fallrisk_jax.report.risk_json import build_report
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene

    cfg = load_config()
    spec = parse_scene(scene_dict([cup("c", (0.2, 0.1)), cup("d", (0.0, 0.0))]))
    res = score_jit(build_scene(spec, cfg, SHAPES), init_params(cfg), cfg, ("wind",))
    seg = Segmentation(labels=np.zeros(0, np.int32), names=["c", "d"], n_points=[812, 40],
                       seen_fraction=[0.4567, 1.0])
    objs = build_report(spec, res, init_params(cfg), cfg, seg)["objects"]
    assert [(o["n_points"], o["seen_fraction"]) for o in objs] == [(812, 0.4567), (40, 1.0)]
    assert all("n_points" not in o for o in build_report(spec, res, init_params(cfg), cfg)["objects"])

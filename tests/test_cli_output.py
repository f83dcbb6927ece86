"""What score prints: --format table|json|csv, a one-line screen when nothing is at risk (naming a stronger
setting that does move something, checked by scoring at it), --version, exit codes in --help, --keep-going
(exit 3, OUT/errors.jsonl), and each warning once."""

import csv
import io
import json
import logging

import numpy as np
import pytest

from fallrisk_jax.cli import main

from .test_cli_fields import ROOM_NAMES, room_file

room = pytest.fixture(room_file, name="room")  # the same scene file as test_cli_fields


def test_formats_rank_the_same_objects(tmp_path, room, capsys):
    assert (
        main(["score", str(room), "--out", str(tmp_path / "o"), "--field", "wind", "--format", "json"]) == 0
    )
    rows = json.loads(capsys.readouterr().out)
    report = json.loads((tmp_path / "o" / "risk.json").read_text())
    assert [r["rank"] for r in rows] == [1, 2, 3] and sorted(r["object"] for r in rows) == sorted(ROOM_NAMES)
    risk = {o["id"]: o["risk_J"]["wind"] for o in report["objects"]}
    assert [r["risk_J"]["wind"] for r in rows] == sorted(risk.values(), reverse=True)
    assert rows[0]["object"] == "bottle" and rows[0]["flagged"]["wind"]
    assert main(["score", str(room), "--out", str(tmp_path / "c"), "--field", "wind", "--format", "csv"]) == 0
    table = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [t["object"] for t in table] == [r["object"] for r in rows]
    assert [float(t["p_fall[wind]"]) for t in table] == [r["p_fall"]["wind"] for r in rows]
    assert main(["score", str(room), "--out", str(tmp_path / "t"), "--field", "wind"]) == 0
    assert "rank" in capsys.readouterr().out


def test_nothing_at_risk_names_a_setting_that_moves_something(tmp_path, room, capsys):
    assert main(["score", str(room), "--out", str(tmp_path / "o"), "--field", "earthquake"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("nothing at risk")]
    assert len(lines) == 1
    assert "every p_fall < 0.2" in lines[0]
    # the smallest rung that flags something (0.5 g before the quake's rocking response, now 0.4 g)
    assert "--field earthquake:pga_g=0.4 would flag bottle" in lines[0]
    # independent check: scored at that setting the bottle is flagged, at the rung below (0.3 g) nothing is
    for pga, flagged in (("0.4", True), ("0.3", False)):
        assert (
            main(["score", str(room), "--out", str(tmp_path / pga), "--field", f"earthquake:pga_g={pga}"])
            == 0
        )
        out = capsys.readouterr().out
        assert ("nothing at risk" not in out) == flagged
        r = json.loads((tmp_path / pga / "risk.json").read_text())
        assert any(o["flagged"]["earthquake"] for o in r["objects"]) == flagged
    p03 = {o["id"]: o["p_fall"]["earthquake"] for o in r["objects"]}
    assert max(p03.values()) < 0.2
    # something at risk: no such line
    assert main(["score", str(room), "--out", str(tmp_path / "w"), "--field", "earthquake,wind"]) == 0
    assert "nothing at risk" not in capsys.readouterr().out


@pytest.mark.slow  # the gradients' compile
def test_sensitivity_says_nothing_is_at_risk(tmp_path, room, capsys):
    assert main(["sensitivity", str(room), "--field", "earthquake"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert (
        out[0].startswith("nothing at risk under earthquake")
        and "earthquake:pga_g=0.4 would flag bottle" in out[0]
    )


def test_version_and_exit_codes_in_help(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip().startswith("fallrisk ")
    for argv in (
        ["--help"],
        ["score", "--help"],
        ["fit", "--help"],
        ["sensitivity", "--help"],
        ["validate", "--help"],
    ):
        assert main(argv) == 0
        text = " ".join(capsys.readouterr().out.split())
        assert "exit codes: 0 ok; 2 bad input" in text and "3 some inputs failed" in text, argv


def test_keep_going_scores_the_rest_and_exits_3(tmp_path, room, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    ghost = tmp_path / "ghost.json"
    out = tmp_path / "o"
    argv = ["score", str(room), str(bad), str(ghost), "--out", str(out), "--field", "wind", "--quiet"]
    assert (
        main(argv) == 2 and not out.exists()
    )  # default: a bad input given explicitly aborts, nothing written
    capsys.readouterr()
    assert main(argv + ["--keep-going"]) == 3
    err = capsys.readouterr().err
    errors = {
        e["input"]: e["error"] for e in map(json.loads, (out / "errors.jsonl").read_text().splitlines())
    }
    assert set(errors) == {str(bad), str(ghost)}
    assert "not valid JSON" in errors[str(bad)] and "no such file" in errors[str(ghost)]
    assert "2 of 3 inputs failed" in err and "Traceback" not in err
    r = json.loads((out / "room" / "risk.json").read_text())
    alone = tmp_path / "alone"
    assert main(["score", str(room), "--out", str(alone), "--field", "wind", "--quiet"]) == 0
    a = json.loads((alone / "risk.json").read_text())
    assert [o["p_fall"] for o in r["objects"]] == [o["p_fall"] for o in a["objects"]]
    assert not (out / "bad").exists()


def test_each_warning_prints_once(tmp_path, capsys, monkeypatch):
    from .test_perception import _synthetic

    # as in a plain interpreter: no root handler (pytest's log capture would hide Python's last-resort print)
    monkeypatch.setattr(logging.root, "handlers", [])

    pts, _ = _synthetic()
    pts = pts[np.random.default_rng(0).choice(len(pts), 40000, replace=False)]
    np.save(tmp_path / "scan_mm.npy", pts * 1000.0)  # in millimetres: perception warns and rescales
    assert (
        main(
            [
                "score",
                str(tmp_path / "scan_mm.npy"),
                "--out",
                str(tmp_path / "o"),
                "--field",
                "wind",
                "--quiet",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert sum("assuming millimetres" in ln for ln in err.splitlines()) == 1, err
    assert "warning: scan_mm.npy:" in err

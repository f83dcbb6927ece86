"""``errors.read_parsed``: every way a text input can fail is one InputError line naming the fix."""
import json
import os
import tomllib

import pytest

from fallrisk_jax.cli import main
from fallrisk_jax.errors import InputError, read_parsed


def test_parses_valid_text(tmp_path):
    p = tmp_path / "a.json"
    p.write_text('{"x": [1, 2]}')
    assert read_parsed(p, json.loads, "JSON") == {"x": [1, 2]}


@pytest.mark.parametrize(("make", "expect"), [
    (lambda p: None, "no such file; check the path"),
    (lambda p: p.mkdir(), "is a folder, not a JSON file"),
    (lambda p: p.write_bytes(b"\xff\xfe\x00binary"), "not valid JSON (not UTF-8 text); fix the file"),
    (lambda p: p.write_text('{"a": 1,\n "b" 2}'), "not valid JSON (Expecting ':' delimiter at line 2)"),
    (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "not valid JSON (nested too deeply)"),
])
def test_each_failure_is_one_line(tmp_path, make, expect):
    p = tmp_path / "in.json"
    make(p)
    with pytest.raises(InputError) as e:
        read_parsed(p, json.loads, "JSON")
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and expect in msg and "\n" not in msg


def test_prefix_format_and_fixes(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[grid\nvoxel = 1")
    with pytest.raises(InputError, match=r"^config .*c\.toml: not valid TOML \(.*\); use a TOML table$"):
        read_parsed(p, tomllib.loads, "TOML", prefix="config ", invalid_fix="use a TOML table")
    with pytest.raises(InputError, match=r"^--truth .*: no such file; give the oracle's truth file$"):
        read_parsed(tmp_path / "t.json", json.loads, "JSON", prefix="--truth ",
                    missing_fix="give the oracle's truth file")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_file(tmp_path):
    p = tmp_path / "locked.json"
    p.write_text("{}")
    p.chmod(0)
    with pytest.raises(InputError, match="permission denied"):
        read_parsed(p, json.loads, "JSON")


def test_binary_scene_json_is_refused_in_one_line(tmp_path, capsys):
    """A .json that is not text reached json.loads through read_text() as a UnicodeDecodeError traceback."""
    p = tmp_path / "scene.json"
    p.write_bytes(bytes(range(256)))
    out = tmp_path / "out"
    assert main(["score", str(p), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "not UTF-8" in err[0]
    assert not out.exists()

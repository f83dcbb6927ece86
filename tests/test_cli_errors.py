"""Every command: missing files, bad values and wrong types end in one `error:` line and exit 2 (in-process:
an uncaught exception fails the test), and nothing is written."""

import json

import numpy as np
import pytest

from fallrisk_jax.cli import main

from .test_cli_fields import ROOM

CASES = [
    ([], "required: COMMAND"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["score", "{room}", "--out", "{out}", "--config", "{tmp}/missing.toml"], "no such file"),
    (["score", "{room}", "--out", "{out}", "--config", "{broken}"], "not valid TOML"),
    (["score", "{room}", "--out", "{out}", "--params", "{tmp}/missing.json"], "no such file"),
    (["score", "{room}", "--out", "{out}", "--params", "{broken}"], "not valid JSON"),
    (["score", "{room}", "--out", "{out}", "--format", "xml"], "invalid choice: 'xml'"),
    (["score", "{room}", "--out", "{out}", "--set", "wind.speed_ms"], "expected key=value"),
    (["score", "{tmp}", "--out", "{out}"], "two inputs share a name"),
    (["fit", "{tmp}/missing.csv", "--scenes", "{tmp}/sc", "--out", "{out}/p.json"], "no such file"),
    (["fit", "{data}", "--scenes", "{tmp}/nowhere", "--out", "{out}/p.json"], "not a folder"),
    (
        ["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--steps", "abc"],
        "invalid int value",
    ),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--steps", "0"], "must be >= 1"),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--lr", "-1"], "must be > 0"),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--folds", "3"], "use fewer folds"),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--fit", "nonsense"], "nonsense"),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{out}/p.json", "--method", "sgd"], "invalid choice"),
    (["sensitivity", "{tmp}/missing.json"], "no such file"),
    (["sensitivity", "{room}", "--params", "{broken}"], "not valid JSON"),
    (["sensitivity", "{room}", "--field", "push"], "Physion"),
    (["sensitivity", "{room}", "--field", "earthquake:pga_g=0.3,earthquake:pga_g=0.5"], "named twice"),
    (["sensitivity", "{room}", "--out", "{out}", "--config", "{broken}"], "not valid TOML"),
    (["validate", "{tmp}/missing.json", "--field", "wind"], "no such file"),
    (["validate", "{room}"], "required: --field"),
    (["score", "{room}", "--out", "{out}", "--field", "push"], "Physion"),
    (["mocap"], "required: file"),
    (["physion", "--bogus"], "required: --out"),
    (["score", "{room}", "--out", "{room}"], "is a file"),
    (["sensitivity", "{room}", "--out", "{room}"], "is a file"),
    (["fit", "{data}", "--scenes", "{tmp}/sc", "--out", "{tmp}/sc"], "is a folder"),
    # sensitivity and validate read scans through score's loader (same message)
    (["score", "{nan}", "--out", "{out}"], "are NaN/inf"),
    (["sensitivity", "{nan}"], "are NaN/inf"),
    (["validate", "{nan}", "--field", "wind"], "are NaN/inf"),
]


@pytest.mark.parametrize(
    "argv,needle", CASES, ids=[" ".join(c[0][:2]) + f" #{i}" for i, c in enumerate(CASES)]
)
def test_bad_input_is_one_error_line(tmp_path, capsys, argv, needle):
    room = tmp_path / "room.json"
    room.write_text(json.dumps(ROOM))
    (tmp_path / "room.npy").write_bytes(b"")  # a second input named "room" (for the collision case)
    broken = tmp_path / "broken.toml"
    broken.write_text("{not toml or json")
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "s0.json").write_text(json.dumps(dict(ROOM, name="s0")))
    data = tmp_path / "sc" / "j.csv"
    data.write_text("scene,object,p_yes,n_raters\ns0,bottle,0.8,10\n")
    nan = tmp_path / "scan.npy"
    np.save(nan, np.full((100, 3), np.nan))
    out = tmp_path / "out"
    argv = [a.format(tmp=tmp_path, room=room, broken=broken, data=data, out=out, nan=nan) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and needle in err and "Traceback" not in err, err
    assert len(err.splitlines()) == 1, err
    assert not out.exists()

"""Atomic outputs: a writer that fails (or is interrupted, or a run killed by a signal) leaves the old file or
the complete new one, never a partial one, and no temporary that a later run could take for output."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fallrisk_jax.report.atomic import (
    TMP_PREFIX,
    atomic_path,
    dumps_json,
    round_floats,
    write_json_atomic,
    write_savefig_atomic,
)

from .conftest import ROOT
from .helpers import cup, scene_dict


def _leftovers(folder):
    return sorted(p.name for p in folder.rglob(f"{TMP_PREFIX}*"))


def test_success_replaces_and_keeps_suffix_and_mode(tmp_path):
    target = tmp_path / "sub" / "risk_top.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(TMP_PREFIX)
        assert tmp.suffix == ".png" and tmp.name.endswith("_risk_top.png")
        assert not target.exists()  # nothing at the real name until the write is complete
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and _leftovers(tmp_path) == []
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's private 0600


@pytest.mark.parametrize("exc", [ValueError, KeyboardInterrupt])
def test_failure_keeps_old_file_and_removes_temporary(tmp_path, exc):
    target = tmp_path / "risk.json"
    target.write_text("old")
    with pytest.raises(exc), atomic_path(target) as tmp:
        tmp.write_text("half a docu")
        raise exc("boom")
    assert target.read_text() == "old" and _leftovers(tmp_path) == []


def test_savefig_infers_format_from_the_temporary_name(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    write_savefig_atomic(fig, tmp_path / "a.png", dpi=50)
    write_savefig_atomic(fig, tmp_path / "a.pdf")
    plt.close(fig)
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "a.pdf").read_bytes()[:5] == b"%PDF-"
    assert _leftovers(tmp_path) == []


def test_json_sorted_keys_and_six_significant_digits(tmp_path):
    rng = np.random.default_rng(0)
    xs = rng.normal(size=200) * 10.0 ** rng.integers(-8, 8, 200)
    xs = np.concatenate([xs, [0.0, -0.0, 1.0, 123456789.0]])
    doc = {"z": [float(x) for x in xs], "a": {"y": np.float32(0.1), "b": True, "n": None, "i": 7}}
    p = write_json_atomic(tmp_path / "x.json", doc)
    text = p.read_text()
    back = json.loads(text)
    assert list(back) == ["a", "z"] and list(back["a"]) == ["b", "i", "n", "y"]
    ref = [float(np.format_float_scientific(x, precision=5, unique=False)) for x in xs]  # 6 sig. digits
    assert back["z"] == ref
    assert back["a"] == {"b": True, "i": 7, "n": None, "y": 0.1}
    assert text == dumps_json(json.loads(text))  # a fixed point: rewriting gives the same bytes
    assert round_floats(float("nan")) != round_floats(float("nan"))  # non-finite floats pass through
    assert write_json_atomic(tmp_path / "full.json", {"v": 1 / 3}, digits=None).read_text().count("3") > 10


_SLOW_REPLACE = """
import os, sys, time
_replace = os.replace
def _slow(src, dst, *a, **k):
    _replace(src, dst, *a, **k)
    if os.path.basename(dst) == "risk.json":
        time.sleep(1.0)
os.replace = _slow
from fallrisk_jax.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _run_and_kill(tmp_path, sig, n=6):
    inp = tmp_path / "in"
    inp.mkdir()
    sizes = {}
    for i in range(n):
        objs = [cup(f"c{j}", (-0.5 + 0.2 * j, 0.1 * (i % 3))) for j in range(1 + i % 3)]
        (inp / f"s{i}.json").write_text(json.dumps(scene_dict(objs)))
        sizes[f"s{i}"] = len(objs)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # The run pauses after each risk.json lands (a patched os.replace, in the child only), so the signal
    # always arrives between reports, however loaded the machine is (under pytest-xdist a free-running child
    # could write all of them before the parent's next poll).
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_REPLACE, "score", str(inp), "--out", str(out),
                             "--field", "wind", "--figures", "--quiet"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.time()
    while not list(out.glob("*/risk.json")) and proc.poll() is None and time.time() - t0 < 600:
        time.sleep(0.01)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()}"
    proc.send_signal(sig)
    rc = proc.wait(60)
    written = sorted(out.glob("*/risk.json"))
    assert 0 < len(written) < n, "killed while writing: some reports written, not all"
    for p in written:
        doc = json.loads(p.read_text())  # each present one is complete
        assert len(doc["objects"]) == sizes[p.parent.name]
    return out, rc


def test_sigterm_mid_batch_leaves_complete_reports_and_no_temporaries(tmp_path):
    out, rc = _run_and_kill(tmp_path, signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM
    assert _leftovers(out) == []


def test_sigkill_mid_batch_leaves_complete_reports_and_nothing_taken_for_output(tmp_path):
    from fallrisk_jax.report.html import entries_from_dir

    out, rc = _run_and_kill(tmp_path, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    # a SIGKILL cannot be caught: a temporary may remain, but hidden and never under an output's name
    reports = {p.parent.name for p in out.glob("*/risk.json")}
    assert {label for label, _, _ in entries_from_dir(out)} == reports
    assert all(n.startswith(TMP_PREFIX) and n not in ("risk.json", "risk_top.png") for n in _leftovers(out))


def test_disk_full_midway_keeps_the_previous_report(tmp_path, monkeypatch):
    """`fallrisk score` hit by ENOSPC half-way through writing risk.json: the old report is intact."""
    from pathlib import Path

    from fallrisk_jax.cli import main

    f = tmp_path / "s.json"
    f.write_text(json.dumps(scene_dict([cup("c", (0.55, 0.0))])))
    out = tmp_path / "out"
    assert main(["score", str(f), "--out", str(out), "--field", "wind", "--quiet"]) == 0
    old = (out / "risk.json").read_bytes()
    real = Path.write_text

    def half_then_enospc(self, data, *a, **k):
        real(self, data[: len(data) // 2], *a, **k)
        raise OSError(28, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", half_then_enospc)
    assert main(["score", str(f), "--out", str(out), "--field", "wind", "--quiet",
                 "--set", "wind.speed_ms=30"]) == 2
    monkeypatch.undo()
    assert (out / "risk.json").read_bytes() == old and _leftovers(out) == []


_leaf = (st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.text(max_size=6)
         | st.floats(allow_nan=True, allow_infinity=True, width=64))
_doc = st.recursive(_leaf, lambda inner: st.lists(inner, max_size=4) | st.tuples(inner, inner)
                    | st.dictionaries(st.text(max_size=5), inner, max_size=4), max_leaves=30)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(_doc, st.sampled_from([1, 2, 4]))
def test_dumps_json_is_the_text_of_json_dumps(doc, indent):
    """``dumps_json`` writes the outputs' JSON with its own encoder (faster than ``json.dumps``' pure-Python
    one with an indent): the same text, for any nesting, key order, string (non-ASCII, escapes) and float
    (NaN, infinities, subnormals, -0.0)."""
    want = json.dumps(doc, indent=indent, sort_keys=True) + "\n"
    assert dumps_json(doc, indent=indent, digits=None) == want
    assert dumps_json({1: [doc]}, digits=None) == json.dumps({1: [doc]}, indent=1, sort_keys=True) + "\n"

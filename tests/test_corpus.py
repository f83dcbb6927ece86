"""The bad-input corpus (``tests/corpus``): every case, run through ``main`` in this one process, exits 2 with
one ``error:`` line holding its keywords, no traceback, and writes nothing into its output folder."""
from __future__ import annotations

import time

import pytest

from fallrisk_jax.cli import main

from .corpus.cases import CASES
from .corpus.make_corpus import make


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return make(tmp_path_factory.mktemp("corpus"))


def test_corpus_covers_every_command():
    assert len(CASES) >= 40
    assert len({c[0] for c in CASES}) == len(CASES)
    commands = {"score", "demo", "fit", "sensitivity", "validate", "mocap", "physion"}
    assert {c[1].split()[0] for c in CASES} == commands


@pytest.mark.parametrize("argv,keywords", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_in_one_line(corpus, tmp_path, capsys, argv, keywords):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    rc = main([a.format(c=corpus, out=out) for a in argv.split()])
    took = time.perf_counter() - t0
    cap = capsys.readouterr()
    err = cap.err.strip()
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning: ")]
    assert rc == 2, (rc, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err + cap.out, err
    missing = [k for k in keywords if k not in lines[0]]
    assert not missing, (missing, lines[0])
    assert not out.exists() or not any(out.rglob("*")), sorted(out.rglob("*"))
    assert took < 20, f"{took:.1f} s: refused too late (after scoring?)"

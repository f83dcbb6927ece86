"""Shared fixtures: the shared data folder (skip with a reason when absent) and scene builders."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

# no persistent compilation cache in tests (it would carry state between runs and into the user's cache
# folder); tests/test_batch.py turns it on in a temporary folder where it tests it. Subprocesses inherit this.
os.environ["FALLRISK_JAX_CACHE_DIR"] = "off"

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"


def need_shared(sub: str = "") -> Path:
    p = DATA / sub
    if not p.exists():
        pytest.skip(f"{p} is absent: the shared data folder (../shared/data beside the repo) is needed")
    return p


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return need_shared()

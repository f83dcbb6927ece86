"""Shared fixtures: the shared data folder (skip with a reason when absent) and scene builders."""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

# the package's own persistent compilation cache is off in tests (it would carry state between runs and into
# the user's cache folder); tests/test_batch.py turns it on in a temporary folder where it tests it.
# Subprocesses inherit this.
os.environ["FALLRISK_JAX_CACHE_DIR"] = "off"

# One JAX compilation cache for this test session only: a fresh temporary folder made by the process that runs
# the session (the xdist controller, or the only process), inherited by the xdist workers and every
# subprocess through JAX's own environment variables, removed when the session ends. Workers and child
# processes compile many of the same programs (the score programs at the shared padded shapes, every
# eagerly-dispatched op); each is compiled once a session instead of once a process. Nothing survives the
# session, so no run depends on an earlier one. Tests whose subject is a fresh compile or the package's cache
# drop it from their child's environment (``without_session_cache``).
SESSION_CACHE_ENV = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                     "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")


def without_session_cache(env: dict[str, str]) -> dict[str, str]:
    """``env`` less the session's compilation cache: a child process that must compile for itself."""
    return {k: v for k, v in env.items() if k not in SESSION_CACHE_ENV}


def pytest_configure(config):
    if hasattr(config, "workerinput"):  # an xdist worker: the controller made the folder, the env carries it
        return
    if os.environ.get("FALLRISK_JAX_TEST_CACHE", "").lower() == "off":  # (to time the suite without it)
        return
    folder = tempfile.mkdtemp(prefix="fallrisk_jax_test_jax_cache_")
    config._fallrisk_session_cache = folder
    os.environ.update(dict(zip(SESSION_CACHE_ENV, (folder, "0", "0"), strict=True)))
    if "jax" in sys.modules:  # (imported by a plugin before this hook: tell its config too)
        import jax

        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_unconfigure(config):
    folder = getattr(config, "_fallrisk_session_cache", None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)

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

"""Shared fixtures: the shared data folder (skip with a reason when absent) and scene builders."""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import pytest

# no persistent compilation cache in tests (it would carry state between runs and into the user's cache
# folder; subprocesses inherit this). Where a test's subprocesses score what its own process has just scored,
# ``persistent_cache`` below turns it on in one temporary folder of the session; tests/test_batch.py also
# tests the cache itself in a folder of its own.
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


# ------------------------------------------------------------------------- persistent compilation cache
# A test whose subprocesses (Dask workers) score what this process has just scored turns
# JAX's persistent compilation cache on in one temporary folder of the session: this process's `fallrisk
# score` runs (``batch.cache.enable`` reads FALLRISK_JAX_CACHE_DIR) write their compiled programs there and
# the subprocesses, which inherit the variable, load them instead of compiling them again. A hit is still a
# real run of the program in the subprocess: it parses, builds, traces and lowers for itself, and the cache
# key is a hash of that lowered program (and of the compile options and the backend), so a subprocess whose
# program differs in any way misses and compiles its own. Off again (this process's JAX included) after.


@pytest.fixture(scope="session")
def compile_cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("jax_cache")


@contextmanager
def persistent_cache(folder: Path):
    """FALLRISK_JAX_CACHE_DIR=folder inside; after it, the variable as it was and JAX's cache off."""
    import jax
    from jax._src import compilation_cache

    from fallrisk_jax.batch.cache import ENV

    min_s = jax.config.jax_persistent_cache_min_compile_time_secs
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(ENV, str(folder))
        try:
            yield folder
        finally:
            jax.config.update("jax_compilation_cache_dir", None)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", min_s)
            compilation_cache.reset_cache()


# ------------------------------------------------------------------------------------------ xdist scheduling
# `make test` runs `-n auto --dist loadscope`: a module is one unit of work, so its module fixtures (a scene
# built and scored once, one compile shared by its tests) are built on one worker. xdist hands the units out
# largest first by their NUMBER of tests, which sends the slowest modules (a wheel build, fresh-process and
# two-device subprocesses: one to four tests each, 30-60 s) last, where one worker can be left finishing
# them while the other idles. Instead the units go out by their measured cost (longest first, the classic
# LPT rule), and the modules whose tests share no costly module fixture are split into one unit a test.
# Scheduling only: every test runs, in its module's own order; a module missing here costs 0 and goes after
# those listed.
# Costs: CPU seconds (user+sys, the tests' subprocesses included) of each module in one `make test` run
# (-n 2 --dist loadscope, 694 tests, 1666 s in all); modules under 2 s are left out. test_batch,
# test_determinism and test_wheel since scaled by their measured before/after ratio (the same tests, -n 0,
# one after the other on one machine): the persistent cache of test_batch's subprocesses (151 -> 88: its
# five scoring tests 137.6 -> 74.6) and a venv without pip of its own (test_wheel 34.5 -> 32.1).
# test_determinism's fresh process compiles for itself (a cache hit would hide a compile that differs).
MODULE_COST = {
    "test_pipeline.py": 151, "test_properties.py": 125, "test_sharding.py": 125, "test_paths.py": 116,
    "test_determinism.py": 120, "test_human.py": 97, "test_calibrate.py": 77, "test_batch.py": 72,
    "test_sensitivity.py": 67, "test_cli.py": 63, "test_stacks.py": 56, "test_perception.py": 47,
    "test_sim.py": 43, "test_cli_fields.py": 42, "test_fields_risk.py": 41, "test_wheel.py": 36,
    "test_wind_physics.py": 29, "test_calibrate_mujoco.py": 28, "test_physion_fit.py": 25,
    "test_cli_output.py": 24, "test_validation.py": 24, "test_physics.py": 24, "test_ordered.py": 24,
    "test_atomic.py": 24, "test_rankings.py": 23, "test_stacks_sim.py": 17, "test_cli_validate.py": 13,
    "test_raster.py": 9, "test_fuzz_readers.py": 9, "test_risk_reference.py": 8, "test_quake_rocking.py": 6,
    "test_api.py": 5, "test_human_sweeps.py": 5, "test_perception_stability.py": 4,
    "test_perception_config.py": 4, "test_physics_shared.py": 4, "test_geom2d.py": 4, "test_viz.py": 4,
    "test_perception_coverage.py": 3, "test_perception_resting.py": 3, "test_cli_errors.py": 2,
}
# no costly module fixture: each test is a unit of its own (two-device and fresh-process subprocesses)
SPLIT_MODULES = {"test_sharding.py", "test_determinism.py"}


def _module(nodeid: str) -> str:
    return nodeid.split("::", 1)[0].rsplit("/", 1)[-1]


def pytest_collection_modifyitems(config, items):
    """On an xdist worker (whose collection order the scheduler below follows): modules in decreasing cost,
    a stable sort, so each module's tests keep their order. A one-process run keeps pytest's order."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        items.sort(key=lambda it: -MODULE_COST.get(_module(it.nodeid), 0.0))


try:
    from xdist.scheduler import LoadScopeScheduling
except ImportError:  # pragma: no cover - xdist is a dev dependency; without it there is nothing to schedule
    LoadScopeScheduling = None

if LoadScopeScheduling is not None:

    class CostScopeScheduling(LoadScopeScheduling):
        """``--dist loadscope`` with the units in collection order (cost order, above) and the modules in
        SPLIT_MODULES split into one unit a test."""

        def _split_scope(self, nodeid: str) -> str:
            if _module(nodeid) in SPLIT_MODULES:
                return nodeid
            return super()._split_scope(nodeid)

    @pytest.hookimpl(tryfirst=True)
    def pytest_xdist_make_scheduler(config, log):
        if config.getvalue("dist") != "loadscope":
            return None
        config.option.loadscopereorder = False  # keep the cost order of pytest_collection_modifyitems
        return CostScopeScheduling(config, log)

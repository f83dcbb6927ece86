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
# Since scaled again the same way (-n 0, per-test CPU, compile counts from jax_log_compiles, load 10-15):
# test_pipeline's shared programs (jit == no-jit, float64 gradients, report masses: those tests 120 -> ~67 s
# at equal load), test_properties' jit == no-jit after test_pipeline's in their group (~30 -> 2.6 s, no
# compile), test_paths' jitted grid helpers (791 -> 276 compiles, its changed tests ~-16 s), and
# test_determinism's scene-alone test in test_batch's unit (40.1 -> 11.1 s after test_batch's `alone`);
# "module::test" entries are single tests of a split module that joined a group (conftest.GROUPS).
MODULE_COST = {
    "test_pipeline.py": 101, "test_properties.py": 98, "test_sharding.py": 125, "test_paths.py": 102,
    "test_determinism.py": 96, "test_human.py": 97, "test_calibrate.py": 77, "test_batch.py": 72,
    "test_determinism.py::test_batch_and_alone_give_identical_bytes": 9,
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
# modules (or single tests: "module::test") that compile the same programs run in one unit (one process), so
# each program is compiled once there: the op-by-op jit == no-jit checks of test_pipeline and test_properties
# score scenes of one padded shape (helpers.SHAPES), ~600 single-op programs that the second finds compiled;
# test_determinism's scene-alone runs are test_batch's `alone` fixture's (the same inputs, config and fields)
GROUPS = {"test_pipeline.py": "engine", "test_properties.py": "engine",
          "test_batch.py": "batch", "test_determinism.py::test_batch_and_alone_give_identical_bytes": "batch"}


def _module(nodeid: str) -> str:
    return nodeid.split("::", 1)[0].rsplit("/", 1)[-1]


def _unit(nodeid: str) -> str:
    """The xdist unit of a test (or of a MODULE_COST key): its group, itself (a split module), its module."""
    m = _module(nodeid)
    test = nodeid.split("::")[1].split("[")[0] if "::" in nodeid else ""
    group = GROUPS.get(f"{m}::{test}", GROUPS.get(m))
    if group is not None:
        return f"group:{group}"
    return nodeid if m in SPLIT_MODULES else m


def _cost(nodeid: str) -> float:
    """The cost that orders a test's unit: its group's (the sum of its members' MODULE_COST entries), else its
    module's."""
    unit = _unit(nodeid)
    if unit.startswith("group:"):
        return sum(c for k, c in MODULE_COST.items() if _unit(k) == unit)
    return MODULE_COST.get(_module(nodeid), 0.0)


def pytest_collection_modifyitems(config, items):
    """On an xdist worker (whose collection order the scheduler below follows): units (a module, a test of a
    split module, a group) in decreasing cost, a stable sort, so each unit's tests keep their order and a
    group's are contiguous. A one-process run keeps pytest's order."""
    def order(nodeid: str) -> tuple[float, str]:
        unit = _unit(nodeid)
        return -_cost(nodeid), unit if unit.startswith("group:") else _module(nodeid)

    if os.environ.get("PYTEST_XDIST_WORKER"):
        items.sort(key=lambda it: order(it.nodeid))


try:
    from xdist.scheduler import LoadScopeScheduling
except ImportError:  # pragma: no cover - xdist is a dev dependency; without it there is nothing to schedule
    LoadScopeScheduling = None

if LoadScopeScheduling is not None:

    class CostScopeScheduling(LoadScopeScheduling):
        """``--dist loadscope`` with the units in collection order (cost order, above), the modules in
        SPLIT_MODULES split into one unit a test and those in GROUPS joined into one unit a group."""

        def _split_scope(self, nodeid: str) -> str:
            return _unit(nodeid)

    @pytest.hookimpl(tryfirst=True)
    def pytest_xdist_make_scheduler(config, log):
        if config.getvalue("dist") != "loadscope":
            return None
        config.option.loadscopereorder = False  # keep the cost order of pytest_collection_modifyitems
        return CostScopeScheduling(config, log)

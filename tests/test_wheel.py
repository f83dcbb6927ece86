"""The wheel: build it, install it into a fresh venv, run ``fallrisk demo`` from another folder."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("fallrisk_jax", "pyproject.toml", "README.md", "LICENSE")


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stdout[-3000:]}\n" \
                              f"{p.stderr[-3000:]}"
    return p


def _build_wheel(tmp: Path) -> Path:
    """Build from a copy of the sources (no build/ or egg-info left in the repo, no stale files taken in)."""
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", tmp / "dist", src]
    major = int(version("setuptools").split(".")[0]) if _has("setuptools") else 0
    if major >= 77:  # the build backend pyproject.toml asks for is here: no download needed
        cmd.insert(4, "--no-build-isolation")
    _run(cmd, cwd=tmp, timeout=600)
    (whl,) = (tmp / "dist").glob("fallrisk_jax-*.whl")
    return whl


def _has(dist: str) -> bool:
    try:
        version(dist)
    except Exception:
        return False
    return True


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_wheel_installs_and_runs_demo(tmp_path):
    whl = _build_wheel(tmp_path)
    names = zipfile.ZipFile(whl).namelist()
    for need in ("fallrisk_jax/data/demo_room.json", "fallrisk_jax/data/body_defaults.json",
                 "fallrisk_jax/engine/pipeline.py", "fallrisk_jax/report/html.py"):
        assert need in names, f"{need} missing from the wheel"
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    meta = zipfile.ZipFile(whl).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "Requires-Python: >=3.11" in meta and "License-Expression: MIT" in meta

    venv = tmp_path / "venv"
    # without pip of its own (bootstrapping it costs ~4 CPU s): this interpreter's pip installs into it
    _run([sys.executable, "-m", "venv", "--without-pip", venv], timeout=300)
    vpy = venv / "bin" / "python"
    # the dependencies come from this interpreter's site-packages (appended after the venv's own, so the
    # installed wheel wins over any editable install of the repo there)
    purelib = _run([vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip()
    deps = [p for p in sys.path if p.endswith(("site-packages", "dist-packages")) and Path(p).is_dir()]
    (Path(purelib) / "_deps_from_test_env.pth").write_text("\n".join(deps) + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    # --ignore-installed: the test env's own fallrisk_jax (an editable install) is visible through the .pth;
    # install beside it without touching it
    _run([sys.executable, "-m", "pip", "--python", vpy, "install", "--no-deps", "--ignore-installed", "-q",
          whl], env=env, timeout=300)

    away = tmp_path / "elsewhere"
    away.mkdir()
    where = _run([vpy, "-c", "import fallrisk_jax; print(fallrisk_jax.__file__)"], cwd=away, env=env).stdout
    assert Path(where.strip()).resolve().is_relative_to(venv.resolve()), where
    p = _run([venv / "bin" / "fallrisk", "demo", "--out", "demo_out"], cwd=away, env=env, timeout=1100)
    report = json.loads((away / "demo_out" / "risk.json").read_text())
    assert len(report["objects"]) == 12 and "lamp" in p.stdout
    assert (away / "demo_out" / "risk_top.png").stat().st_size > 10_000

"""Benchmark: score the built-in demo room (6 x 6 x 2.5 m, 12 objects, 5 cm voxels).

Reports compile and steady-state (warm) times separately, for the whole device path (voxel occupancy +
physics + earthquake + wind + risk) and for the stages, with a float64 NumPy-free baseline of the same
jitted function run without jit (op-by-op dispatch) side by side.  Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax

from fallrisk_jax.cli import demo_scene_path
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.pipeline import score, score_jit
from fallrisk_jax.scene.device import build_scene, needed_shapes
from fallrisk_jax.scene.spec import load_scene_json


def timeit(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--fields", default="earthquake,wind")
    a = ap.parse_args()
    fields = tuple(a.fields.split(","))
    cfg = load_config()
    params = init_params(cfg)
    spec = load_scene_json(demo_scene_path())
    shapes = needed_shapes(spec, cfg)

    t0 = time.perf_counter()
    scene = build_scene(spec, cfg)
    jax.block_until_ready(scene)
    t_build_first = time.perf_counter() - t0
    t_build = timeit(lambda: build_scene(spec, cfg), a.repeat)

    t0 = time.perf_counter()
    jax.block_until_ready(score_jit(scene, params, cfg, fields))
    t_compile = time.perf_counter() - t0
    t_warm = timeit(lambda: score_jit(scene, params, cfg, fields), a.repeat)
    # baseline: the same function op by op (no jit)
    with jax.disable_jit():
        t_nojit = timeit(lambda: score(scene, params, cfg, fields), 1)
    out = {
        "scene": spec.name, "objects": len(spec.objects), "grid": list(shapes.grid),
        "voxel_m": cfg.grid.voxel_size_m, "fields": list(fields), "devices": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "build_scene_first_s": round(t_build_first, 4), "build_scene_warm_s": round(t_build, 4),
        "score_compile_s": round(t_compile, 4), "score_warm_s": round(t_warm, 4),
        "scan_to_risk_warm_s": round(t_build + t_warm, 4),
        "baseline_nojit_s": round(t_nojit, 4), "speedup_vs_nojit": round(t_nojit / max(t_warm, 1e-9), 1),
        "target_warm_s": 0.5,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()

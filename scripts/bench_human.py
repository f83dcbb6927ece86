"""Benchmark: the human (passer-by) field on the dev rooms, in batches, through ``pipeline.score_batch``.

The 6 dev-oracle rooms (``../shared/data/oracle_dev/scenes``) are padded to one shape and cycled to fill
batches of ``--batch`` rooms (default 8) at ``--voxel`` metres (default 0.1: the path grid is the voxel grid).
Reports the compile time (first call minus a warm call) and the warm time per batch (best of ``--repeat``,
``block_until_ready``), rooms/s, the same two as process CPU seconds (all threads: on a shared machine less
sensitive to the other jobs than wall time), and the Spearman rank correlation of the per-object p_fall with
the stored passer-by truth (all 64 objects, each room scored once, at the default 5 cm voxels like
``tests/test_human.py``). The script uses only the public API, so the same file measures another checkout
(``PYTHONPATH=<other tree>``) for a side-by-side baseline. Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.pipeline import score_batch, stack_scenes
from fallrisk_jax.fitting.metrics import spearman
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import load_scene_json

ROOT = Path(__file__).resolve().parents[1]
DEV = ROOT.parent / "shared" / "data" / "oracle_dev"


def _batch(specs, cfg, n):
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = [build_scene(specs[i % len(specs)], cfg, shapes) for i in range(n)]
    return stack_scenes(scenes), shapes


def _spearman(specs, truth, cfg, params):
    scenes, _ = _batch(specs, cfg, len(specs))
    out = score_batch(scenes, params, cfg, ("human",))["human"]
    p = np.asarray(out.p_fall)
    pred, tr = [], []
    for i, spec in enumerate(specs):
        for j, o in enumerate(spec.objects):
            pred.append(float(p[i, j]))
            tr.append(truth[i][o.name]["p_fall"])
    return float(spearman(np.array(pred), np.array(tr))), len(pred)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--voxel", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sources", type=int, default=None, help="human.n_sources (default: the config's)")
    ap.add_argument("--no-spearman", action="store_true")
    ap.add_argument("--data", type=Path, default=DEV, help="the dev oracle folder (scenes/, truth/)")
    a = ap.parse_args()
    if not (a.data / "scenes").exists():
        print(f"error: {a.data} is absent: the shared dev oracle is needed (give --data)", file=sys.stderr)
        raise SystemExit(2)
    paths = sorted((a.data / "scenes").glob("scene_*.json"))
    specs = [load_scene_json(p) for p in paths]
    truth = [json.loads((a.data / "truth" / p.name).read_text())["fields"]["human"] for p in paths]
    over = {} if a.sources is None else {"human.n_sources": str(a.sources)}
    cfg = load_config(None, {"grid.voxel_size_m": str(a.voxel), **over})
    params = init_params(cfg)
    scenes, shapes = _batch(specs, cfg, a.batch)
    jax.block_until_ready(scenes)

    def call():
        return jax.block_until_ready(score_batch(scenes, params, cfg, ("human",)))

    t0, c0 = time.perf_counter(), time.process_time()
    call()
    t_first, c_first = time.perf_counter() - t0, time.process_time() - c0
    times, cpu = [], []
    for _ in range(a.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        call()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    t_warm, c_warm = min(times), min(cpu)
    res = dict(rooms=len(specs), batch=a.batch, voxel_m=a.voxel, grid=list(shapes.grid),
               n_sources=cfg.human.n_sources,
               warm_batch_s=round(t_warm, 4), rooms_per_s=round(a.batch / t_warm, 2),
               compile_s=round(t_first - t_warm, 3), first_call_s=round(t_first, 3),
               cpu_warm_batch_s=round(c_warm, 4), cpu_compile_s=round(c_first - c_warm, 3),
               target_rooms_per_s=10.0, target_compile_s=10.0)
    if not a.no_spearman:
        cfg5 = load_config(None, over)
        rho, n = _spearman(specs, truth, cfg5, init_params(cfg5))
        res.update(spearman_vs_truth=round(rho, 4), spearman_objects=n,
                   spearman_voxel_m=cfg5.grid.voxel_size_m)
    res.update(cpu_load_1min=round(os.getloadavg()[0], 2), cpus=os.cpu_count(), backend=jax.default_backend(),
               tree=str(Path(sys.modules["fallrisk_jax"].__file__).resolve().parents[1].name))
    print(json.dumps(res))


if __name__ == "__main__":
    main()

"""Benchmark: the engine against the MuJoCo validator (``fallrisk validate``) on the same rooms.

Per room and field: the engine's time for the room (``score_jit``, one field; compile separately, warm = best
of ``--repeat`` with block_until_ready) and the validator's wall time for ``--trials`` Monte-Carlo trials
(``validate.sim.simulate``, the function behind ``fallrisk validate``, ``--workers`` processes), their ratio,
and the rank agreement (Spearman, average ranks) between the engine's p_fall and the simulated fall frequency,
per field over all objects of the rooms. Rooms: the shared ``oracle_dev`` scenes (``--rooms`` of them,
optionally only their first ``--objects`` objects). Fields: earthquake 0.5 g, wind 12 m/s, human (one pass).
Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np
from bench_rooms import DATA

from fallrisk_jax.commands.validate import sim_field
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params
from fallrisk_jax.engine.pipeline import score_jit
from fallrisk_jax.fitting import metrics
from fallrisk_jax.report.risk_json import write_json_atomic
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene


def _subset(doc: dict, n: int | None) -> dict:
    if n is None:
        return doc
    keep, names = [], set()
    furn = {f["name"] for f in doc["furniture"]}
    for o in doc["objects"]:
        sup = o["support"].split("/")[0]
        if len(keep) < n and (sup in furn or sup == "floor" or sup in names):
            keep.append(o)
            names.add(o["name"])
    return {**doc, "objects": keep}


def engine_time(spec, cfg, params, field: str, repeat: int) -> tuple[dict, float, float]:
    scene = build_scene(spec, cfg)
    if field == "human":
        from fallrisk_jax.human.field import check_walkable
        check_walkable(scene, cfg)
    t0 = time.perf_counter()
    out = jax.block_until_ready(score_jit(scene, params, cfg, (field,)))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(score_jit(scene, params, cfg, (field,)))
        best = min(best, time.perf_counter() - t0)
    p = np.asarray(out[field].p_fall)
    return {o.name: float(p[i]) for i, o in enumerate(spec.objects)}, first - best, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=2, help="N oracle_dev scenes (from --start)")
    ap.add_argument("--start", type=int, default=0, help="index of the first oracle_dev scene")
    ap.add_argument("--objects", type=int, default=None, help="only each room's first N objects")
    ap.add_argument("--fields", default="earthquake,wind,human")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--pga", type=float, default=0.5)
    ap.add_argument("--wind", type=float, default=12.0)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=Path("bench_out/vs_sim"))
    a = ap.parse_args()
    from fallrisk_jax.validate.sim import simulate

    files = sorted((a.data / "oracle_dev" / "scenes").glob("scene_*.json"))[a.start:a.start + a.rooms]
    if not files:
        raise SystemExit(f"error: no oracle_dev scenes under {a.data}; put the shared data beside the "
                         f"repository (../shared/data) or pass --data")
    cfg = load_config()
    params = from_physical({"pga_g": a.pga, "wind_speed_ms": a.wind}, base=init_params(cfg))
    fields = a.fields.split(",")
    rows, pooled = [], {f: ([], []) for f in fields}
    t_all = time.perf_counter()
    for path in files:
        spec = parse_scene(_subset(json.loads(path.read_text()), a.objects), source=str(path))
        for f in fields:
            model_p, compile_s, warm_s = engine_time(spec, cfg, params, f, a.repeat)
            sim_name, extra = sim_field(f, params)
            t0 = time.perf_counter()
            res = simulate(spec, sim_name, a.trials, a.seed, workers=a.workers, progress=False, **extra)
            sim_s = time.perf_counter() - t0
            names = [o.name for o in spec.objects]
            ours = np.array([model_p[n] for n in names])
            sim = np.array([res[n][0] for n in names])
            pooled[f][0].extend(ours)
            pooled[f][1].extend(sim)
            row = {"room": spec.name, "field": f, "sim_field": sim_name, "objects": len(names),
                   "trials": a.trials, "sim_s": round(sim_s, 3),
                   "sim_ms_per_trial": round(1e3 * sim_s / a.trials, 2),
                   "engine_warm_s": round(warm_s, 5), "engine_compile_s": round(compile_s, 3),
                   "speedup_warm": round(sim_s / warm_s, 1),
                   "speedup_incl_compile": round(sim_s / (warm_s + compile_s), 2),
                   "spearman_room": (round(metrics.spearman(ours, sim), 3)
                                     if len(names) > 2 and np.ptp(sim) > 0 and np.ptp(ours) > 0 else None),
                   "sim_nonzero": int((sim > 0).sum())}
            rows.append(row)
            print(json.dumps(row), flush=True)
    per_field = {}
    for f, (ours, sim) in pooled.items():
        ours, sim = np.array(ours), np.array(sim)
        fr = [r for r in rows if r["field"] == f]
        per_field[f] = {
            "objects": len(ours), "sim_nonzero": int((sim > 0).sum()),
            "spearman": round(metrics.spearman(ours, sim), 3) if np.ptp(sim) > 0 else None,
            "sim_s_per_room": round(float(np.mean([r["sim_s"] for r in fr])), 3),
            "engine_warm_s_per_room": round(float(np.mean([r["engine_warm_s"] for r in fr])), 5),
            "speedup_warm_min": min(r["speedup_warm"] for r in fr),
            "speedup_warm_mean": round(float(np.mean([r["speedup_warm"] for r in fr])), 1)}
    summary = {"benchmark": "vs_sim", "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
               "workers": a.workers, "trials": a.trials, "rooms": [p.stem for p in files],
               "fields": per_field,
               "target_speedup": 1000,
               "meets_target": all(v["speedup_warm_min"] >= 1000 for v in per_field.values()),
               "wall_s": round(time.perf_counter() - t_all, 1)}
    a.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.out / "vs_sim.json", {"rows": rows, "summary": summary})
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

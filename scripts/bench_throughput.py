"""Benchmark: rooms per second end to end (scene JSON files -> risk.json files), per field and batch size.

Rooms are perturbed copies of the shared scenes (``bench_rooms.make_rooms``) in a temporary folder. For each
field and batch size B the in-process path is the package's own: ``load_scene`` -> ``needed_shapes`` /
``common_shapes`` -> ``build_scene`` (-> ``check_walkable`` for the human field, as ``fallrisk score``
does) -> ``score_jit`` (B = 1) or ``stack_scenes`` + ``score_batch`` -> ``build_report`` +
``write_json_atomic`` of every room's risk.json. The first run compiles (``compile_s`` = its scoring time
minus the warm one); the warm run (best of ``--repeat``) gives ``rooms_per_s``. ``peak_rss_mb``: the
process's peak resident memory during that configuration. ``--cli`` also times the real command
``fallrisk score DIR --out OUT --field F --quiet`` as a subprocess (start-up and compile included).

Latency: one room alone (``score_jit``, warm, block_until_ready) against its object count (subsets of the
largest room's objects at the configured voxel size) and its grid cells (the whole room at several voxel
sizes), per field, on a log-log plot (``OUT/latency_loglog.png``) with the fitted slopes. Last line: one JSON
object.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from bench_rooms import DATA, PeakRSS, make_rooms, source_scenes

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes
from fallrisk_jax.inputs import load_scene
from fallrisk_jax.report.risk_json import build_report, write_json_atomic
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import parse_scene


def end_to_end(files: list[Path], cfg, params, fields: tuple[str, ...], out: Path) -> dict:
    """JSON files -> risk.json files; seconds per stage."""
    t0 = time.perf_counter()
    specs = [load_scene(f, cfg) for f in files]
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs]) if len(specs) > 1 else None
    scenes = [build_scene(s, cfg, shapes) for s in specs]
    if "human" in fields:
        from fallrisk_jax.human.field import check_walkable
        for sc in scenes:
            check_walkable(sc, cfg)
    jax.block_until_ready(scenes)
    t1 = time.perf_counter()
    if len(scenes) == 1:
        results = [score_jit(scenes[0], params, cfg, fields)]
    else:
        batch = score_batch(stack_scenes(scenes), params, cfg, fields)
        results = [jax.tree_util.tree_map(lambda x, i=i: x[i], batch) for i in range(len(scenes))]
    jax.block_until_ready(results)
    t2 = time.perf_counter()
    for f, spec, r in zip(files, specs, results, strict=True):
        write_json_atomic(out / f.stem / "risk.json", build_report(spec, r, params, cfg))
    t3 = time.perf_counter()
    return {"load_build_s": t1 - t0, "score_s": t2 - t1, "write_s": t3 - t2, "total_s": t3 - t0,
            "grid": list(scenes[0].grid.occupancy.shape), "K": int(scenes[0].objects.valid.shape[0])}


def throughput(files, cfg, params, field: str, batches: list[int], repeat: int, out: Path) -> list[dict]:
    rows = []
    for b in batches:
        with PeakRSS() as mem:
            cold = end_to_end(files[:b], cfg, params, (field,), out)
            warm = min((end_to_end(files[:b], cfg, params, (field,), out) for _ in range(repeat)),
                       key=lambda r: r["total_s"])
        row = {"field": field, "batch": b, "rooms_per_s": round(b / warm["total_s"], 3),
               "warm_total_s": round(warm["total_s"], 4), "warm_score_s": round(warm["score_s"], 4),
               "warm_load_build_s": round(warm["load_build_s"], 4), "warm_write_s": round(warm["write_s"], 4),
               "cold_total_s": round(cold["total_s"], 3),
               "compile_s": round(max(cold["score_s"] - warm["score_s"], 0.0), 3),
               "peak_rss_mb": round(mem.peak, 1), "grid": warm["grid"], "K": warm["K"]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def cli_runs(files, field: str, batches: list[int], tmp: Path, extra: list[str]) -> list[dict]:
    rows = []
    for b in batches:
        d = tmp / f"cli_in_{b}"
        d.mkdir(parents=True, exist_ok=True)
        for f in files[:b]:
            (d / f.name).write_bytes(f.read_bytes())
        out = tmp / f"cli_out_{field}_{b}"
        cmd = [sys.executable, "-m", "fallrisk_jax.cli", "score", str(d), "--out", str(out), "--field", field,
               "--quiet", *extra]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t0
        n = len(list(out.rglob("risk.json")))
        row = {"field": field, "batch": b, "cli_wall_s": round(dt, 3), "cli_rooms_per_s": round(b / dt, 3),
               "rc": r.returncode, "risk_json_written": n}
        if r.returncode:
            row["stderr"] = r.stderr[-300:]
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _subsets(doc: dict, counts: list[int]) -> list[dict]:
    """Rooms with the first k objects of ``doc`` (objects resting on a left-out object are left out)."""
    out = []
    for k in counts:
        keep: list[dict] = []
        names: set[str] = set()
        for o in doc["objects"]:
            if len(keep) == k:
                break
            sup = o["support"].split("/")[0]
            furn = {f["name"] for f in doc["furniture"]}
            if sup in furn or sup == "floor" or sup in names:
                keep.append(o)
                names.add(o["name"])
        out.append({**doc, "objects": keep, "name": f"{doc['name']}_k{len(keep)}"})
    return out


def latency(fields: tuple[str, ...], voxels: list[float], counts: list[int], sets: dict, repeat: int,
            data: Path) -> list[dict]:
    docs = [json.loads(p.read_text()) for p in source_scenes(data)]
    doc = max(docs, key=lambda d: len(d["objects"]))
    rows = []
    cases = [("objects", sets, d) for d in _subsets(doc, counts)]
    cases += [("grid", {**sets, "grid.voxel_size_m": v}, doc) for v in voxels]
    for kind, s, d in cases:
        cfg = load_config(None, s)
        params = init_params(cfg)
        spec = parse_scene(d)
        scene = build_scene(spec, cfg)
        for f in fields:
            t0 = time.perf_counter()
            jax.block_until_ready(score_jit(scene, params, cfg, (f,)))
            first = time.perf_counter() - t0
            best = float("inf")
            for _ in range(repeat):
                t0 = time.perf_counter()
                jax.block_until_ready(score_jit(scene, params, cfg, (f,)))
                best = min(best, time.perf_counter() - t0)
            row = {"series": kind, "field": f, "objects": len(spec.objects),
                   "grid_cells": int(np.prod(scene.grid.occupancy.shape)), "voxel_m": cfg.grid.voxel_size_m,
                   "latency_s": round(best, 5), "compile_s": round(first - best, 3)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def slopes(rows: list[dict]) -> dict:
    out = {}
    for series, x in (("objects", "objects"), ("grid", "grid_cells")):
        for f in sorted({r["field"] for r in rows}):
            pts = [(r[x], r["latency_s"]) for r in rows if r["series"] == series and r["field"] == f]
            if len({p[0] for p in pts}) >= 2:
                lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
                out[f"{f}_vs_{x}"] = round(float(np.polyfit(lx, ly, 1)[0]), 3)
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fallrisk_jax.report.atomic import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, series, x, label in ((axes[0], "objects", "objects", "objects in the room"),
                                 (axes[1], "grid", "grid_cells", "voxel grid cells")):
        for f in sorted({r["field"] for r in rows}):
            pts = sorted((r[x], r["latency_s"]) for r in rows if r["series"] == series and r["field"] == f)
            if pts:
                ax.loglog(*zip(*pts, strict=True), "o-", label=f)
        ax.set_xlabel(label)
        ax.set_ylabel("one room's warm latency (s)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_title("latency vs objects (fixed grid)")
    axes[1].set_title("latency vs grid cells (all objects)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fields", default="earthquake,wind,human")
    ap.add_argument("--batches", default="1,8,32,128")
    ap.add_argument("--repeat", type=int, default=2, help="warm runs per configuration (best is kept)")
    ap.add_argument("--set", action="append", default=[], help="config key=value for every run")
    ap.add_argument("--human-batches", default=None,
                    help="batch sizes for the human field (default: --batches); it is the slow field")
    ap.add_argument("--voxels", default="0.1,0.07,0.05,0.035", help="grid series of the latency plot")
    ap.add_argument("--counts", default="1,2,4,8,16", help="object-count series of the latency plot")
    ap.add_argument("--no-latency", action="store_true")
    ap.add_argument("--cli", action="store_true", help="also time `fallrisk score DIR` as a subprocess")
    ap.add_argument("--cli-args", default="", help="extra arguments for the --cli command")
    ap.add_argument("--quick", action="store_true", help="batches 1,8; human batch 1; short latency series")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=Path("bench_out/throughput"))
    a = ap.parse_args()
    if a.quick:
        a.batches, a.human_batches, a.voxels, a.counts = "1,8", "1", "0.1,0.05", "1,4,16"
    from fallrisk_jax.config import parse_set
    sets = parse_set(a.set)
    fields = tuple(a.fields.split(","))
    batches = [int(b) for b in a.batches.split(",")]
    hb = [int(b) for b in (a.human_batches or a.batches).split(",")]
    cfg = load_config(None, sets)
    params = init_params(cfg)
    a.out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fallrisk_bench_") as td:
        tmp = Path(td)
        files = make_rooms(max(batches + hb), tmp / "rooms", data=a.data)
        rows, cli = [], []
        for f in fields:
            bs = hb if f == "human" else batches
            rows += throughput(files, cfg, params, f, bs, a.repeat, tmp / "out")
            if a.cli:
                cli += cli_runs(files, f, bs, tmp, a.cli_args.split())
    lat = [] if a.no_latency else latency(fields, [float(v) for v in a.voxels.split(",")],
                                          [int(c) for c in a.counts.split(",")], sets, a.repeat, a.data)
    png = None
    if lat:
        png = a.out / "latency_loglog.png"
        plot(lat, png)
    summary = {"benchmark": "throughput", "device": str(jax.devices()[0]), "n_devices": len(jax.devices()),
               "cpu_count": os.cpu_count(), "voxel_m": cfg.grid.voxel_size_m, "fields": list(fields),
               "rooms_per_s": {f"{r['field']}@{r['batch']}": r["rooms_per_s"] for r in rows},
               "compile_s": {f"{r['field']}@{r['batch']}": r["compile_s"] for r in rows},
               "peak_rss_mb": max((r["peak_rss_mb"] for r in rows), default=None),
               "latency_slopes": slopes(lat), "plot": str(png) if png else None,
               "wall_s": round(time.perf_counter() - t_all, 1)}
    if cli:
        summary["cli_rooms_per_s"] = {f"{r['field']}@{r['batch']}": r["cli_rooms_per_s"] for r in cli}
    doc = {"rows": rows, "cli": cli, "latency": lat, "summary": summary}
    write_json_atomic(a.out / "throughput.json", doc)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

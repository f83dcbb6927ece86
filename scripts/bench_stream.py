"""Benchmark: stream 1,000 dev-kind rooms from scene JSON to risk.json and summary.csv (earthquake + wind at
10 cm voxels), end to end, as ``fallrisk score DIR --out OUT --stream`` runs them.

The rooms are the 16 dev scenes (``../shared/data/oracle_dev/scenes`` 00-05 and ``oracle_dev2`` 00-09; never
the validation scenes 10-15) with every object's size scaled by U(0.97, 1.03) and its yaw turned by
U(-5, 5) deg (seeded). Two runs of the CLI in fresh processes share one temporary persistent compilation
cache: the first compiles (cold), the second finds every program in the cache (warm, "after compile"). For
each, the wall time of the whole process (Python start, imports and cache loads included), the runner's own
rate (its closing line: from the first input read to the last risk.json written), and the peak memory of the
process tree (main + host workers, RSS summed, sampled every 50 ms) and its CPU time (all processes and
threads: on a machine shared with other jobs, the run's own cost; wall time also holds the wait for a
core). Then ``--check`` rooms are scored alone
(``fallrisk score room.json``, their own padded shape: the plain path, side by side as the baseline) and
their risk.json compared byte for byte with the streamed ones. ``--pools N`` instead times N rooms streamed
in this process, warm, with the host work inline, in one spawned process and in one thread. Last line: one
JSON object.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


def base_scenes() -> list[dict]:
    files = sorted((SHARED / "oracle_dev" / "scenes").glob("scene_0[0-5].json"))
    files += sorted((SHARED / "oracle_dev2" / "scenes").glob("scene_0[0-9].json"))
    if not files:
        sys.exit(f"error: {SHARED} holds no dev scenes; the shared data folder is needed")
    return [json.loads(f.read_text()) for f in files]


def perturb(d: dict, rng: np.random.Generator, name: str) -> dict:
    d = copy.deepcopy(d)
    d["name"] = name
    for o in d["objects"]:
        s = float(rng.uniform(0.97, 1.03))
        for k in ("radius", "height"):
            if k in o:
                o[k] = round(o[k] * s, 5)
        if "size" in o:
            o["size"] = [round(v * s, 5) for v in o["size"]]
        o["yaw_deg"] = round(o.get("yaw_deg", 0.0) + float(rng.uniform(-5, 5)), 4)
    return d


def make_rooms(folder: Path, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    base = base_scenes()
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        room = perturb(base[i % len(base)], rng, f"room_{i:04d}")
        (folder / f"room_{i:04d}.json").write_text(json.dumps(room))


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        p = psutil.Process(pid)
        procs = [p] + p.children(recursive=True)
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for q in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            total += q.memory_info().rss
    return total


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_cli(args: list[str], env: dict) -> dict:
    t0, c0 = time.perf_counter(), _children_cpu()
    proc = subprocess.Popen([sys.executable, "-m", "fallrisk_jax.cli", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = [0]

    def sample():
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    err = proc.communicate()[1]
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - c0  # the CLI's process tree, all threads (its own cost on a shared machine)
    th.join()
    if proc.returncode != 0:
        sys.exit(f"error: fallrisk {' '.join(args)} exited {proc.returncode}:\n{err[-2000:]}")
    m = re.search(r"scored (\d+) inputs in ([\d.]+) s", err)
    n, t = (int(m.group(1)), float(m.group(2))) if m else (0, float("nan"))
    return {"wall_s": round(wall, 2), "runner_s": t, "scored": n, "rooms_per_s_runner": round(n / t, 1),
            "rooms_per_s_wall": round(n / wall, 1), "cpu_s": round(cpu, 2),
            "cpu_ms_per_room": round(1e3 * cpu / max(n, 1), 2), "peak_rss_mb": round(peak[0] / 2**20, 1)}


def compare_pools(a) -> None:
    from fallrisk_jax.batch import stream

    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        make_rooms(td / "rooms", a.pools)
        paths = sorted((td / "rooms").glob("*.json"))
        out = {}
        for label, jobs, pool in (("warm-up", 0, "process"), ("inline", 0, "process"),
                                  ("process", 1, "process"), ("thread", 1, "thread")):
            o = stream.Options(out=str(td / label), field=a.fields, batch_size=a.batch_size, jobs=jobs,
                               sets=(("grid.voxel_size_m", str(a.voxel)),), pool=pool, keep_going=True)
            t0 = time.perf_counter()
            n = stream.run_stream(paths, o, lambda i, r: None, lambda i, e: None)
            dt = time.perf_counter() - t0
            out[label] = {"rooms": n, "s": round(dt, 2), "rooms_per_s": round(n / dt, 1)}
            print(label, json.dumps(out[label]), flush=True)
    print(json.dumps({"pools": out, "voxel_m": a.voxel, "batch_size": a.batch_size,
                      "cpu_count": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}))


def stage_times(a) -> None:
    """``--stages N``: N rooms through each stage of the streamed path, one stage at a time over all rooms
    (warm: a first pass compiles), milliseconds per room for each: wall time and CPU time of this process
    (all its threads: on a machine shared with other jobs the CPU time is the stage's own cost, the wall
    time also the wait for a core)."""
    import jax

    from fallrisk_jax.batch.buckets import bucket, score_key
    from fallrisk_jax.batch.host import Settings, config_of
    from fallrisk_jax.batch.outputs import _csv, summary_rows
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import reads_grid, score_batch, score_stacked
    from fallrisk_jax.engine.risk import FieldRisk
    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.report.atomic import dumps_json, write_json_atomic
    from fallrisk_jax.report.risk_json import build_report
    from fallrisk_jax.scene.device import host_scene, needed_shapes, stack_codes, stack_tables

    fields = tuple(a.fields.split(","))
    grid = reads_grid(fields)  # else the grids are not painted (the runner's path: batch.stream.Scorer)
    cfg = config_of(Settings(None, (("grid.voxel_size_m", str(a.voxel)),)))
    params = init_params(cfg)
    phys = jax.device_get(params)
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        make_rooms(td / "rooms", a.stages)
        paths = sorted((td / "rooms").glob("*.json"))
        t: dict[str, float] = {}
        cpu: dict[str, float] = {}

        def clock(name, fn, *args):
            t0, c0 = time.perf_counter(), time.process_time()
            r = fn(*args)
            t[name] = t.get(name, 0.0) + time.perf_counter() - t0
            cpu[name] = cpu.get(name, 0.0) + time.process_time() - c0
            return r

        def prep(spec):
            sh = bucket(needed_shapes(spec, cfg), cfg.grid.round_cells)
            return host_scene(spec, cfg, sh, raster=grid), score_key(sh, grid)

        def split(host, j):
            return {f: FieldRisk(*(x[j] for x in host[f])) for f in fields}

        def score(sc):  # the runner's path on one device (batch.stream.Scorer)
            if not grid:
                return jax.block_until_ready(score_batch(sc, params, cfg, fields))
            return jax.block_until_ready(score_stacked(sc, params, cfg, fields))

        def stack(hs):
            return jax.block_until_ready(stack_codes(hs) if grid else stack_tables(hs))

        for rep in range(2):  # the first pass compiles; the second is timed (fresh files, as a new --out)
            t.clear()
            cpu.clear()
            specs = [clock("parse", lambda p: read_input(p, cfg).spec, p) for p in paths]
            hosts = [clock("host_scene", prep, s) for s in specs]
            groups: dict = {}
            for i, (_, k) in enumerate(hosts):
                groups.setdefault(k, []).append(i)
            B = a.batch_size
            chunks = [idx[j:j + B] for idx in groups.values() for j in range(0, len(idx), B)]
            results: dict[int, dict] = {}
            for idx in chunks:
                hs = [hosts[i][0] for i in idx]
                hs += [hs[0]] * (a.batch_size - len(hs))
                sc = clock("stack", stack, hs)
                host = clock("device_get", jax.device_get, clock("score_batch", score, sc))
                for j, i in enumerate(idx):
                    results[i] = clock("split", split, host, j)
            for i, spec in enumerate(specs):
                doc = clock("build_report", build_report, spec, results[i], phys, cfg)
                clock("dumps_json", dumps_json, doc)
                clock("write_atomic", write_json_atomic, td / f"out{rep}" / f"r{i}" / "risk.json", doc)
                clock("summary_rows", lambda p, d: _csv(summary_rows(str(p), d, list(fields))), paths[i], doc)
        n = len(paths)
        per = {k: round(1e3 * v / n, 2) for k, v in t.items()}
        per_cpu = {k: round(1e3 * v / n, 2) for k, v in cpu.items()}
        print(json.dumps({"stages_ms_per_room": per, "total_ms_per_room": round(sum(per.values()), 2),
                          "stages_cpu_ms_per_room": per_cpu,
                          "total_cpu_ms_per_room": round(sum(per_cpu.values()), 2),
                          "rooms": n, "chunks": len(chunks), "buckets": len(groups),
                          "batch_size": a.batch_size, "voxel_m": a.voxel, "cpu_count": os.cpu_count(),
                          "load_avg_1min": round(os.getloadavg()[0], 2)}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--voxel", type=float, default=0.1)
    ap.add_argument("--fields", default="earthquake,wind")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--jobs", type=int, default=None, help="host workers (default: the CLI's)")
    ap.add_argument("--check", type=int, default=8, help="rooms scored alone and compared byte for byte")
    ap.add_argument("--pools", type=int, default=0, metavar="N",
                    help="only compare host pools: N rooms in this process, warm, with host work inline "
                         "(--jobs 0), in one spawned process and in one thread")
    ap.add_argument("--stages", type=int, default=0, metavar="N",
                    help="only time each stage of the streamed path over N rooms in this process (warm)")
    a = ap.parse_args()
    if a.stages:
        return stage_times(a)
    if a.pools:
        return compare_pools(a)
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        make_rooms(td / "rooms", a.n)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "FALLRISK_JAX_CACHE_DIR": str(td / "cache")}
        # not --quiet: the closing line has the runner's count and time (no progress bar: stderr is a pipe)
        common = ["--field", a.fields, "--set", f"grid.voxel_size_m={a.voxel}", "--stream",
                  "--batch-size", str(a.batch_size)] + ([] if a.jobs is None else ["--jobs", str(a.jobs)])
        cold = run_cli(["score", str(td / "rooms"), "--out", str(td / "cold"), *common], env)
        print("cold", json.dumps(cold), flush=True)
        warm = run_cli(["score", str(td / "rooms"), "--out", str(td / "warm"), *common], env)
        print("warm", json.dumps(warm), flush=True)
        # the baseline: rooms scored alone (the plain path), one process, each its own padded shape
        from fallrisk_jax.cli import main as cli

        idx = np.linspace(0, a.n - 1, a.check).astype(int) if a.check else []
        same, t_alone, diffs = 0, [], []
        for i in idx:
            name = f"room_{i:04d}"
            t0 = time.perf_counter()
            assert cli(["score", str(td / "rooms" / f"{name}.json"), "--out", str(td / "alone" / name),
                        "--field", a.fields, "--set", f"grid.voxel_size_m={a.voxel}", "--quiet",
                        "--no-cache"]) == 0
            t_alone.append(time.perf_counter() - t0)
            ra, rs = (json.loads((td / d / name / "risk.json").read_text()) for d in ("alone", "warm"))
            same += (td / "alone" / name / "risk.json").read_bytes() == (td / "warm" / name / "risk.json"
                                                                          ).read_bytes()
            diffs += [abs(oa[q][f] - os_[q][f]) / max(abs(oa[q][f]), 1e-12)
                      for oa, os_ in zip(ra["objects"], rs["objects"], strict=True)
                      for q in ("p_fall", "risk_J") for f in oa[q]]
        rows = sum(1 for _ in (td / "warm" / "summary.csv").open()) - 1
        n_obj = sum(len(json.loads((td / "warm" / f"room_{i:04d}" / "risk.json").read_text())["objects"])
                    for i in range(a.n))
    import jax

    print(json.dumps({
        "rooms": a.n, "voxel_m": a.voxel, "fields": a.fields.split(","), "batch_size": a.batch_size,
        "jobs": a.jobs, "cpu_count": os.cpu_count(), "device": str(jax.devices()[0]),
        "cold": cold, "warm": warm, "summary_rows": rows, "objects": n_obj,
        "alone_checked": len(idx), "alone_identical": same,
        "alone_max_rel_diff": max(diffs, default=0.0),
        "alone_s_per_room_median": round(float(np.median(t_alone)), 3) if t_alone else None,
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }))


if __name__ == "__main__":
    main()

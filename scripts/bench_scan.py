"""Time one real scan from file to risk.json, per stage, and the peak memory of a synthetic 10M-point cloud
(in a child process, so that its peak RSS is its own).

    python scripts/bench_scan.py [path] [--repeat 3] [--field earthquake,wind] [--big 10000000 | --no-big]

The stages are the ones ``fallrisk score`` runs: load, perception (its own sub-stages), build_scene (voxels),
score (jitted engine, ``block_until_ready``), report (risk.json written atomically). The first run pays the
JIT compile (``first_run``: its stage times, reported separately); the last of the warm repeats is reported
as the steady state (``file_to_risk_json_s``), with the CPU time of each stage (``cpu``: process time,
all threads; on a shared machine it moves less with the load than wall time) and the 1-minute load
average. Default path: ../shared/data/scans/tum_desk. The last line is one JSON object
with the times (seconds) and ``big``: the synthetic cloud's points, time and peak RSS (MB).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def synthetic_cloud(n: int, seed: int = 0) -> np.ndarray:
    """``n`` points (z up, metres): a 6x6 m floor, a 1.2x0.8 m table at 0.72 m with legs, boxes on it and on
    the floor, 2 mm noise; float32 to keep the input itself small."""
    rng = np.random.default_rng(seed)
    parts = []  # (weight, sampler)

    def plane(x0, x1, y0, y1, z, k):
        return np.stack([rng.uniform(x0, x1, k), rng.uniform(y0, y1, k), np.full(k, z)], axis=1)

    def box(c, s, k):
        face = rng.integers(0, 5, k)  # no bottom face
        u = rng.uniform(-0.5, 0.5, (k, 3)) * s
        ax = np.array([0, 0, 1, 1, 2])[face]
        sg = np.array([-1, 1, -1, 1, 1])[face]
        u[np.arange(k), ax] = sg * np.asarray(s)[ax] / 2
        return u + np.asarray(c)

    k_floor, k_top = int(0.6 * n), int(0.2 * n)
    k_rest = n - k_floor - k_top
    parts.append(plane(-3, 3, -3, 3, 0.0, k_floor))
    parts.append(plane(-0.6, 0.6, -0.4, 0.4, 0.72, k_top))
    boxes = [((sx * 0.55, sy * 0.35, 0.35), (0.04, 0.04, 0.7)) for sx in (-1, 1) for sy in (-1, 1)]
    boxes += [((0.2, 0.1, 0.82), (0.1, 0.1, 0.2)), ((-0.3, -0.1, 0.76), (0.16, 0.12, 0.08)),
              ((1.2, 1.0, 0.15), (0.2, 0.2, 0.3))]
    for c, s in boxes:
        parts.append(box(c, s, k_rest // len(boxes)))
    pts = np.concatenate(parts).astype(np.float32)
    pts += rng.normal(0, 0.002, pts.shape).astype(np.float32)
    return pts


def run_big(n: int) -> dict:
    import resource

    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import PointCloud

    pts = synthetic_cloud(n)
    t0 = time.perf_counter()
    spec, seg = perceive(PointCloud(pts, frame_hint="z_up"))
    dt = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
    return {"points": int(n), "perceive_s": round(dt, 2), "peak_rss_mb": round(rss_mb, 1),
            "objects": len(spec.objects), "supports": len(spec.info["supports"]),
            "within_8gb": rss_mb < 8192}


def main(argv=None) -> int:
    import tempfile

    import jax

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.fields import get_field
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.report.risk_json import build_report, write_json_atomic
    from fallrisk_jax.scene.device import build_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("path", nargs="?", default=str(ROOT.parent / "shared" / "data" / "scans" / "tum_desk"))
    ap.add_argument("--repeat", type=int, default=3, help="runs in all; the first pays the compile")
    ap.add_argument("--field", default="earthquake,wind",
                    help="engine field(s), comma-separated, as in fallrisk score")
    ap.add_argument("--big", type=int, default=10_000_000, help="points of the synthetic memory test")
    ap.add_argument("--no-big", action="store_true")
    ap.add_argument("--big-child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.big_child:
        print(json.dumps(run_big(a.big)))
        return 0
    cfg = load_config(None)
    params = init_params(cfg)
    fields = tuple(f.strip() for f in a.field.split(","))
    for f in fields:
        get_field(f)  # unknown names fail here, before any timing
    out, first = {}, None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(max(2, a.repeat)):
            t, c = [time.perf_counter()], [time.process_time()]  # wall, and CPU of all this process' threads

            def mark(t=t, c=c):
                t.append(time.perf_counter())
                c.append(time.process_time())

            cloud = load_input(a.path)
            mark()
            spec, seg = perceive(cloud, cfg)  # as fallrisk score does: [perception] and [material]
            mark()
            scene = build_scene(spec, cfg)
            jax.block_until_ready(scene)
            mark()
            res = score_jit(scene, params, cfg, fields)
            jax.block_until_ready(res)
            mark()
            write_json_atomic(Path(tmp) / "risk.json", build_report(spec, res, params, cfg))
            mark()
            names = ("load_s", "perceive_s", "build_scene_s", "score_s", "report_s")
            stages = {n: t[i + 1] - t[i] for i, n in enumerate(names)}
            stages["file_to_risk_json_s"] = t[-1] - t[0]
            cpu = {n: c[i + 1] - c[i] for i, n in enumerate(names)}
            cpu["file_to_risk_json_s"] = c[-1] - c[0]
            if r == 0:
                first = {k: round(v, 3) for k, v in stages.items()}
            out = {"input": Path(a.path).name, "points": len(cloud.points), "fields": list(fields),
                   **{k: round(v, 3) for k, v in stages.items()},
                   "cpu": {k: round(v, 3) for k, v in cpu.items()},
                   "load_avg_1min": round(os.getloadavg()[0], 1),
                   "perception": {k: round(v, 3) for k, v in seg.timings.items()},
                   "objects": len(spec.objects), "supports": len(spec.info["supports"]),
                   "first_run": first, "target_warm_s": 3.0}
    if not a.no_big:
        r = subprocess.run([sys.executable, __file__, "--big-child", "--big", str(a.big)],
                           capture_output=True, text=True)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
        out["big"] = json.loads(lines[-1]) if lines else {"error": (r.stderr or "no output").strip()[-300:]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

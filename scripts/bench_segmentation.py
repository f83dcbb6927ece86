"""Object recall / precision (IoU >= 0.5) and centre-of-mass error of perception on the dev scans.

    python scripts/bench_segmentation.py [--scenes scene_00 scene_01 ...]

Per scene one line; the last line is one JSON object with the totals.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data" / "oracle_dev"


def match(gt: np.ndarray, pred: np.ndarray, thr: float = 0.5):
    """Pairs (gt id, pred id, IoU) with IoU >= thr between per-point labels (objects are >= 0)."""
    m = (gt >= 0) | (pred >= 0)
    g, p = gt[m].astype(np.int64), pred[m].astype(np.int64)
    gs = {k: int(v) for k, v in zip(*np.unique(g[g >= 0], return_counts=True), strict=True)}
    ps = {k: int(v) for k, v in zip(*np.unique(p[p >= 0], return_counts=True), strict=True)}
    both = (g >= 0) & (p >= 0)
    keys, inter = np.unique(g[both] * 100000 + p[both], return_counts=True)
    out = []
    for k, n in zip(keys, inter, strict=True):
        gi, pi = int(k // 100000), int(k % 100000)
        iou = n / (gs[gi] + ps[pi] - n)
        if iou >= thr:
            out.append((gi, pi, float(iou)))
    return out, len(gs), len(ps)


def evaluate(name: str, cfg=None, score: bool = True) -> dict:
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.scene.spec import load_scene_json

    truth = load_scene_json(SHARED / "scenes" / f"{name}.json")
    cloud = load_input(SHARED / "scans" / f"{name}.ply")
    gt = np.load(SHARED / "scans" / f"{name}_labels.npy")
    t = time.perf_counter()
    spec, seg = perceive(cloud, cfg) if cfg is not None else perceive(cloud)
    dt = time.perf_counter() - t
    pairs, ngt, _ = match(gt, seg.labels)
    npred = len(spec.objects)
    errs = []
    for gi, pi, _ in pairs:
        com_in = spec.to_input(np.array(spec.objects[pi].com))[0]
        errs.append(float(np.linalg.norm(com_in - np.array(truth.objects[gi].com))))
    n_gt = len(truth.objects)
    # earthquake 0.5 g p_fall from the scan's SceneSpec (the engine) against the simulated P(fall), matched
    # objects
    p_scan, p_sim = [], []
    if pairs and score:
        import json

        from fallrisk_jax.config import load_config
        from fallrisk_jax.engine.params import init_params
        from fallrisk_jax.engine.pipeline import score_jit
        from fallrisk_jax.scene.device import build_scene

        cfg_e = load_config(None, {"earthquake.pga_g": 0.5})
        r = score_jit(build_scene(spec, cfg_e), init_params(cfg_e), cfg_e, ("earthquake",))
        pf = np.asarray(r["earthquake"].p_fall)
        sim = json.loads((SHARED / "truth" / f"{name}.json").read_text())["fields"]["earthquake_0.5g"]
        for gi, pi, _ in pairs:
            p_scan.append(float(pf[pi]))
            p_sim.append(float(sim[truth.objects[gi].name]["p_fall"]))
    return {"p_fall_scan": p_scan, "p_fall_sim": p_sim, "scene": name, "gt": n_gt, "pred": npred,
            "matched": len(pairs), "recall": len(pairs) / max(n_gt, 1),
            "precision": len(pairs) / max(npred, 1),
            "com_err_median_m": float(np.median(errs)) if errs else None, "com_errs": errs, "time_s": dt,
            "missed": [truth.objects[i].name for i in range(n_gt) if i not in {a for a, _, _ in pairs}]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="*", default=[f"scene_0{i}" for i in range(6)])
    a = ap.parse_args(argv)
    if not SHARED.exists():
        print(json.dumps({"error": "no dev data at ../shared/data/oracle_dev"}))
        return 1
    rows = [evaluate(s) for s in a.scenes]
    for r in rows:
        print(f"{r['scene']}: gt {r['gt']} pred {r['pred']} matched {r['matched']} recall {r['recall']:.3f} "
              f"precision {r['precision']:.3f} "
              f"median COM err {1000 * (r['com_err_median_m'] or float('nan')):.1f} mm "
              f"time {r['time_s']:.2f}s missed {r['missed']}")
    g = sum(r["gt"] for r in rows)
    p = sum(r["pred"] for r in rows)
    m = sum(r["matched"] for r in rows)
    errs = [e for r in rows for e in r["com_errs"]]
    from scipy.stats import spearmanr

    ps = [v for r in rows for v in r["p_fall_scan"]]
    pt = [v for r in rows for v in r["p_fall_sim"]]
    rho = float(spearmanr(ps, pt).statistic) if len(ps) > 2 and np.ptp(ps) > 0 and np.ptp(pt) > 0 else None
    print(json.dumps({"spearman_eq05_scan_vs_sim": rho, "spearman_n": len(ps), "recall": m / g,
                      "precision": m / max(p, 1), "gt": g, "pred": p, "matched": m,
                      "com_err_median_m": float(np.median(errs)) if errs else None,
                      "com_err_p90_m": float(np.percentile(errs, 90)) if errs else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""How well perception finds the objects of a scan, measured on rendered and on real labelled scans.

    python scripts/bench_segmentation.py --split dev   # oracle_dev 00-05 + oracle_dev2 00-09 (develop)
    python scripts/bench_segmentation.py --split val   # oracle_dev2 10-15 (never tune on these)
    python scripts/bench_segmentation.py --split osd   # the real mOSD scans: learn subset and every 4th (val)
    python scripts/bench_segmentation.py --scenes dev2:scene_03 osd:learn9 [--no-score] [--set key=value]

Rendered rooms (``../shared/data/oracle_dev*``), per scene and in total:
- ``recall`` / ``precision``: objects matched one-to-one (Hungarian) with a reported object whose centre of
  mass (input frame) lies within 8 cm of the true one (the issue's measure);
- ``recall_iou`` / ``precision_iou``: the same with a per-object point IoU >= 0.5 against the point labels;
- ``com_err_median_m``: over the centre-matched pairs;
- ``spearman_eq05``: earthquake 0.5 g P(fall) computed by the engine from the scan's SceneSpec against the
  stored MuJoCo truth (``truth/scene_XX.json``), over the centre-matched pairs of all scenes pooled.
Real mOSD scans (``../shared/data/labelled/osd_learn``, ``learnN_labels.npz``; label // 10 is the object for
labels >= 20): an object is found when a reported object's centre lies within max(5 cm, half the diagonal of
the box of its seen points) of the centre of its seen points (one-to-one), and by point IoU >= 0.5.
``--split osd`` reports the learn subset and every 4th scan (sorted by number; own validation) separately.

``--set perception.key=value`` (or ``key=value``) changes a ``PerceptionConfig`` field. One line per scene,
then one JSON object per group; the last line is one JSON object with every group.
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
DATA = ROOT.parent / "shared" / "data"
SETS = {"dev": DATA / "oracle_dev", "dev2": DATA / "oracle_dev2", "osd": DATA / "labelled" / "osd_learn"}
CENTRE_TOL_M = 0.08  # rendered rooms: a reported centre this close to the true centre of mass
OSD_TOL_MIN_M = 0.05  # mOSD: max(this, half the seen points' box diagonal)
IOU_MIN = 0.5


def osd_scans() -> list[str]:
    names = sorted((p.name[:-len("_labels.npz")] for p in SETS["osd"].glob("learn*_labels.npz")),
                   key=lambda s: int(s[5:]))
    return names


def split_scenes(split: str) -> dict[str, list[str]]:
    """Group name -> scene ids ("dev:scene_00", "dev2:scene_10", "osd:learn0")."""
    if split == "dev":
        return {"dev": [f"dev:scene_{i:02d}" for i in range(6)] + [f"dev2:scene_{i:02d}" for i in range(10)]}
    if split == "dev2":
        return {"dev2": [f"dev2:scene_{i:02d}" for i in range(10)]}
    if split == "val":
        return {"val": [f"dev2:scene_{i:02d}" for i in range(10, 16)]}
    if split in ("osd", "osd_learn", "osd_val"):
        s = osd_scans()
        groups = {"osd_learn": [f"osd:{n}" for k, n in enumerate(s) if k % 4 != 3],
                  "osd_val": [f"osd:{n}" for k, n in enumerate(s) if k % 4 == 3]}
        return groups if split == "osd" else {split: groups[split]}
    raise SystemExit(f"error: unknown split {split!r}; use dev, dev2, val or osd")


def assign(cost: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one pairs (row, col) among the allowed ones (``ok``), the cheapest total cost first by count."""
    from scipy.optimize import linear_sum_assignment

    if cost.size == 0 or not ok.any():
        return []
    c = np.where(ok, cost, 1e6)
    r, k = linear_sum_assignment(c)
    return [(int(a), int(b)) for a, b in zip(r, k, strict=True) if ok[a, b]]


def iou_pairs(gt: np.ndarray, pred: np.ndarray, n_gt: int, n_pred: int) -> list[tuple[int, int, float]]:
    """Pairs (gt, pred, IoU) with IoU >= 0.5 between per-point labels (objects >= 0; one-to-one)."""
    m = (gt >= 0) & (pred >= 0)
    if n_gt == 0 or n_pred == 0:
        return []
    inter = np.zeros((n_gt, n_pred))
    np.add.at(inter, (gt[m].astype(np.int64), pred[m].astype(np.int64)), 1.0)
    gs = np.bincount(gt[gt >= 0].astype(np.int64), minlength=n_gt)[:n_gt]
    ps = np.bincount(pred[pred >= 0].astype(np.int64), minlength=n_pred)[:n_pred]
    iou = inter / np.maximum(gs[:, None] + ps[None, :] - inter, 1)
    return [(a, b, float(iou[a, b])) for a, b in assign(-iou, iou >= IOU_MIN)]


def _perceive(path: Path, cfg):
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input

    cloud = load_input(path)
    t = time.perf_counter()
    spec, seg = perceive(cloud, cfg)
    return cloud, spec, seg, time.perf_counter() - t


def _centres(spec) -> np.ndarray:
    return np.array([spec.to_input(np.asarray(o.com, float))[0] for o in spec.objects]).reshape(-1, 3)


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[len(a), len(b)] Euclidean distances."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)


def bucket_shapes(spec, cfg):
    """The scene's padded sizes rounded up to a few buckets, so that one compile of the scorer serves many
    scans (the earthquake field does not depend on the padding: tests/test_determinism)."""
    from fallrisk_jax.scene.device import Shapes, needed_shapes

    own = needed_shapes(spec, cfg)

    def up(n: int, b: int) -> int:
        return -(-n // b) * b

    return Shapes(K=up(own.K, 16), Ns=up(own.Ns, 16), P=up(own.P, 16), Q=up(own.Q, 32),
                  grid=tuple(up(g, 64) for g in own.grid))


def _eq05(spec) -> np.ndarray:
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    ce = load_config(None, {"earthquake.pga_g": 0.5})
    r = score_jit(build_scene(spec, ce, bucket_shapes(spec, ce)), init_params(ce), ce, ("earthquake",))
    return np.asarray(r["earthquake"].p_fall)


def eval_rendered(sid: str, cfg=None, score: bool = True) -> dict:
    from fallrisk_jax.scene.spec import load_scene_json

    key, name = sid.split(":")
    root = SETS[key]
    truth = load_scene_json(root / "scenes" / f"{name}.json")
    gt = np.load(root / "scans" / f"{name}_labels.npy")
    _, spec, seg, dt = _perceive(root / "scans" / f"{name}.ply", cfg)
    n_gt, n_pred = len(truth.objects), len(spec.objects)
    tc = np.array([o.com for o in truth.objects], float).reshape(-1, 3)
    pc = _centres(spec)
    d = _dist(tc, pc)
    pairs = assign(d, d <= CENTRE_TOL_M)
    ious = iou_pairs(gt, seg.labels, n_gt, n_pred)
    row = {"scene": sid, "gt": n_gt, "pred": n_pred, "matched": len(pairs), "matched_iou": len(ious),
           "centre_errs": [float(d[a, b]) for a, b in pairs], "time_s": dt,
           "iou_errs": [float(d[a, b]) for a, b, _ in ious],
           "missed": [truth.objects[i].name for i in range(n_gt) if i not in {a for a, _ in pairs}],
           "extra": [spec.objects[j].name for j in range(n_pred) if j not in {b for _, b in pairs}],
           "p_scan": [], "p_sim": []}
    if pairs and score:
        pf = _eq05(spec)
        sim = json.loads((root / "truth" / f"{name}.json").read_text())["fields"]["earthquake_0.5g"]
        row["p_scan"] = [float(pf[b]) for _, b in pairs]
        row["p_sim"] = [float(sim[truth.objects[a].name]["p_fall"]) for a, _ in pairs]
    return row


def osd_truth(labels: np.ndarray, pts: np.ndarray, scale: float = 1.0) -> tuple:
    """(per-point object index or -1, [K, 3] centres of the seen points (input units), [K] match radii (m)) of
    an mOSD scan; ``scale``: metres per input unit."""
    lab = labels.astype(np.int64)
    ok = np.isfinite(pts).all(axis=1)
    obj = np.where((lab >= 20) & ok, lab // 10, -1)
    ids = np.unique(obj[obj >= 0])
    gt = np.full(len(lab), -1, np.int64)
    centres, radii = [], []
    for k, i in enumerate(ids):
        m = obj == i
        gt[m] = k
        q = pts[m]
        centres.append(q.mean(axis=0))
        radii.append(max(OSD_TOL_MIN_M, 0.5 * scale * float(np.linalg.norm(q.max(axis=0) - q.min(axis=0)))))
    return gt, np.array(centres).reshape(-1, 3), np.array(radii)


def eval_osd(sid: str, cfg=None, score: bool = False) -> dict:
    _, name = sid.split(":")
    root = SETS["osd"]
    cloud, spec, seg, dt = _perceive(root / f"{name}.pcd", cfg)
    pts = np.asarray(cloud.points, float)
    labels = np.load(root / f"{name}_labels.npz")["label"]
    if len(labels) != len(pts):  # the reader drops the NaN points of the organised 640 x 480 cloud
        from fallrisk_jax.perception.io import _o3d_cloud

        raw = np.asarray(_o3d_cloud(root / f"{name}.pcd")[0], float)
        if len(raw) == len(labels):
            labels = labels[np.isfinite(raw).all(axis=1)]
    if len(labels) != len(pts):
        raise SystemExit(f"error: {name}: {len(labels)} labels for {len(pts)} points")
    s = float(spec.info.get("scale_to_metres", 1.0) or 1.0)  # metres per input unit
    gt, tc, rad = osd_truth(labels, pts, s)
    pc = _centres(spec)
    n_gt, n_pred = len(tc), len(pc)
    d = _dist(tc, pc) * s
    pairs = assign(d, d <= rad[:, None])
    ious = iou_pairs(gt, seg.labels, n_gt, n_pred)
    return {"scene": sid, "gt": n_gt, "pred": n_pred, "matched": len(pairs), "matched_iou": len(ious),
            "centre_errs": [float(d[a, b]) for a, b in pairs], "time_s": dt,
            "missed": [f"object_{i}" for i in range(n_gt) if i not in {a for a, _ in pairs}],
            "extra": [spec.objects[j].name for j in range(n_pred) if j not in {b for _, b in pairs}],
            "p_scan": [], "p_sim": []}


def evaluate(sid: str, cfg=None, score: bool = True) -> dict:
    """One scene's row; ``sid`` "dev:scene_00", "dev2:scene_10", "osd:learn9" (a bare name: oracle_dev)."""
    sid = sid if ":" in sid else f"dev:{sid}"
    return eval_osd(sid, cfg) if sid.startswith("osd:") else eval_rendered(sid, cfg, score)


def summarise(rows: list[dict]) -> dict:
    from scipy.stats import spearmanr

    g = sum(r["gt"] for r in rows)
    p = sum(r["pred"] for r in rows)
    m = sum(r["matched"] for r in rows)
    mi = sum(r["matched_iou"] for r in rows)
    errs = [e for r in rows for e in r["centre_errs"]]
    ps = [v for r in rows for v in r["p_scan"]]
    pt = [v for r in rows for v in r["p_sim"]]
    rho = float(spearmanr(ps, pt).statistic) if len(ps) > 2 and np.ptp(ps) > 0 and np.ptp(pt) > 0 else None
    return {"scenes": len(rows), "gt": g, "pred": p, "matched": m, "recall": round(m / max(g, 1), 4),
            "precision": round(m / max(p, 1), 4), "recall_iou": round(mi / max(g, 1), 4),
            "precision_iou": round(mi / max(p, 1), 4),
            "com_err_median_m": round(float(np.median(errs)), 4) if errs else None,
            "spearman_eq05": None if rho is None else round(rho, 4), "spearman_n": len(ps),
            "time_s": round(sum(r["time_s"] for r in rows), 1)}


def perception_config(sets: list[str]):
    """A ``PerceptionConfig`` with ``key=value`` overrides (``perception.`` prefix optional), or None."""
    if not sets:
        return None
    from dataclasses import fields, replace

    from fallrisk_jax.perception.config import PerceptionConfig

    base = PerceptionConfig()
    types = {f.name: type(getattr(base, f.name)) for f in fields(base)}
    kw = {}
    for s in sets:
        k, _, v = s.partition("=")
        k = k.removeprefix("perception.")
        if k not in types:
            raise SystemExit(f"error: no perception setting {k!r}")
        kw[k] = types[k](v)
    return replace(base, **kw)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="dev",
                    help="dev, dev2, val, osd (osd_learn + osd_val), osd_learn, osd_val")
    ap.add_argument("--scenes", nargs="*", help="ids like dev:scene_00 dev2:scene_12 osd:learn9 (one group)")
    ap.add_argument("--no-score", action="store_true", help="skip the earthquake Spearman (faster)")
    ap.add_argument("--set", action="append", default=[], help="perception.key=value")
    a = ap.parse_args(argv)
    if not SETS["dev2"].exists():
        print(json.dumps({"error": "no data at ../shared/data/oracle_dev2"}))
        return 1
    cfg = perception_config(a.set)
    groups = {"scenes": a.scenes} if a.scenes else split_scenes(a.split)
    out = {}
    for gname, ids in groups.items():
        rows = []
        for sid in ids:
            r = evaluate(sid, cfg, not a.no_score)
            rows.append(r)
            med = np.median(r["centre_errs"]) * 1000 if r["centre_errs"] else float("nan")
            print(f"{sid}: gt {r['gt']} pred {r['pred']} centre-matched {r['matched']} iou-matched "
                  f"{r['matched_iou']} median centre err {med:.1f} mm time {r['time_s']:.1f}s "
                  f"missed {r['missed']} extra {r['extra']}", flush=True)
        out[gname] = summarise(rows)
        print(json.dumps({gname: out[gname]}), flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

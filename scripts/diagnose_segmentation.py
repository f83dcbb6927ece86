"""Why perception misses objects or reports false ones on the rendered rooms: per object, grouped by cause.

    python scripts/diagnose_segmentation.py --split dev [--out diag.json] [--set perception.key=value]

Per missed true object (not centre-matched within 8 cm, ``bench_segmentation``), from the per-point labels:
- ``unseen``: fewer than 15 of its points in the scan;
- ``lost_furniture`` / ``lost_floor``: most of its points labelled furniture (a support, a panel) / floor;
- ``merged``: the reported object holding most of its points holds another true object's points too
  (at least ``MERGE_SHARE`` of that one's);
- ``split``: no reported object holds half its points, two or more hold ``SPLIT_SHARE``;
- ``centre_off``: one reported object holds it alone but its completed centre is over 8 cm off;
- ``partial``: the rest (a few of its points in an object, the others furniture or floor).
``support_found``: whether a reported support surface lies at the miss's base height under its centre.
Each miss also names where it stood (``floor``, ``shelf_bottom`` (board 0), ``shelf`` (a middle board),
``shelf_top``, the furniture kind of a table, counter or chair).

Per reported object matched to no true one: ``furniture_piece`` (most points furniture; with the kind of the
furniture under its centre), ``floor_noise``, ``fragment`` (most points of a true object that another report
matches), ``of_missed`` (most points of a missed true object: the other side of a merge or a centre error).

One line per scene, then a table of counts per cause; the last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_segmentation as bench  # noqa: E402

MERGE_SHARE = 0.25
SPLIT_SHARE = 0.15
MIN_SEEN = 15
SUPPORT_DZ = 0.04  # m: a reported support this close to a missed object's base height ...
SUPPORT_XY = 0.1  # m: ... reaching within this of its centre (xy) held it ("support_found")


def _where(support: str, raw: dict) -> str:
    """Where a true object stood: floor, shelf_bottom / shelf / shelf_top, or the furniture's kind."""
    if support == "floor":
        return "floor"
    name, _, board = support.partition("/")
    f = next((x for x in raw["furniture"] if x["name"] == name), None)
    if f is None:
        return "object"
    if f["type"] == "shelf" and board:
        k, n = int(board), len(f["boards"])
        return "shelf_bottom" if k == 0 else "shelf_top" if k == n - 1 else "shelf"
    return f.get("kind") or f["type"]


def _under(xy: np.ndarray, truth) -> str:
    """The furniture kind whose footprint holds ``xy``, or "open floor"."""
    from fallrisk_jax.geom2d import inside_convex

    for f in truth.furniture:
        if inside_convex(np.asarray(f.footprint), xy[None], margin=-0.05)[0]:
            return f.kind or f.type
    return "open_floor"


def diagnose(sid: str, cfg=None) -> dict:
    from fallrisk_jax.geom2d import inside_convex
    from fallrisk_jax.scene.spec import load_scene_json

    key, name = sid.split(":")
    root = bench.SETS[key]
    truth = load_scene_json(root / "scenes" / f"{name}.json")
    raw = json.loads((root / "scenes" / f"{name}.json").read_text())
    gt = np.load(root / "scans" / f"{name}_labels.npy").astype(np.int64)
    _, spec, seg, _ = bench._perceive(root / "scans" / f"{name}.ply", cfg)
    pred = np.asarray(seg.labels, np.int64)
    n_gt, n_pred = len(truth.objects), len(spec.objects)
    tc = np.array([o.com for o in truth.objects], float).reshape(-1, 3)
    pc = bench._centres(spec)
    d = bench._dist(tc, pc)
    pairs = bench.assign(d, d <= bench.CENTRE_TOL_M)
    m_gt, m_pred = {a for a, _ in pairs}, {b for _, b in pairs}
    # joint counts: rows true object or -1 furniture / -2 floor, columns reported object or -1/-2/-3
    inter = np.zeros((n_gt, n_pred))
    ok = (gt >= 0) & (pred >= 0)
    np.add.at(inter, (gt[ok], pred[ok]), 1.0)
    gsize = np.bincount(gt[gt >= 0], minlength=n_gt)[:n_gt]
    psize = np.bincount(pred[pred >= 0], minlength=n_pred)[:n_pred]
    rows = []
    for i in range(n_gt):
        if i in m_gt:
            continue
        o = truth.objects[i]
        mine = gt == i
        n = int(mine.sum())
        share_f = float(np.mean(pred[mine] == -1)) if n else 0.0
        share_fl = float(np.mean(pred[mine] == -2)) if n else 0.0
        sh = inter[i] / max(n, 1)
        j = int(np.argmax(sh)) if n_pred else -1
        cause = "partial"
        if n < MIN_SEEN:
            cause = "unseen"
        elif share_f > 0.5:
            cause = "lost_furniture"
        elif share_fl > 0.5:
            cause = "lost_floor"
        elif j >= 0 and sh[j] >= 0.5:
            others = [k for k in range(n_gt) if k != i and inter[k, j] >= MERGE_SHARE * max(gsize[k], 1)]
            cause = "merged" if others else "centre_off"
        elif (sh >= SPLIT_SHARE).sum() >= 2:
            cause = "split"
        zb = o.center[2] - o.size[2] / 2
        found = zb < 0.02 or any(abs(sf.z - zb) < SUPPORT_DZ and inside_convex(
            np.asarray(sf.polygon), np.asarray(o.com[:2])[None], margin=-SUPPORT_XY)[0]
            for sf in spec.surfaces if not sf.unbounded)
        rows.append({"scene": sid, "kind": "missed", "name": o.name, "cause": cause,
                     "support_found": bool(found),
                     "where": _where(raw["objects"][i]["support"], raw), "points": n,
                     "share_furniture": round(share_f, 3), "share_floor": round(share_fl, 3),
                     "best_share": round(float(sh[j]), 3) if j >= 0 else 0.0,
                     "best_centre_err_m": round(float(d[i, j]), 3) if j >= 0 else None,
                     "height_m": round(float(o.size[2]), 3), "z_base": round(o.center[2] - o.size[2] / 2, 3)})
    for j in range(n_pred):
        if j in m_pred:
            continue
        mine = pred == j
        g = gt[mine]
        share_f = float(np.mean(g == -1))
        share_fl = float(np.mean(g == -2))
        col = inter[:, j] / max(psize[j], 1)
        i = int(np.argmax(col)) if n_gt else -1
        if i >= 0 and col[i] > max(share_f, share_fl):
            cause = "fragment" if i in m_gt else "of_missed"
        elif share_f >= share_fl:
            cause = "furniture_piece"
        else:
            cause = "floor_noise"
        o = spec.objects[j]
        rows.append({"scene": sid, "kind": "extra", "name": o.name, "cause": cause,
                     "under": _under(pc[j, :2], truth), "points": int(psize[j]),
                     "share_furniture": round(share_f, 3), "share_floor": round(share_fl, 3),
                     "true_object": truth.objects[i].name if cause in ("fragment", "of_missed") else None,
                     "centre": [round(float(x), 3) for x in pc[j]], "height_m": round(float(o.size[2]), 3)})
    return {"scene": sid, "gt": n_gt, "pred": n_pred, "matched": len(pairs), "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="dev", help="dev, dev2 or val (rendered rooms)")
    ap.add_argument("--scenes", nargs="*")
    ap.add_argument("--set", action="append", default=[], help="perception.key=value")
    ap.add_argument("--out", help="write every row as JSON here")
    a = ap.parse_args(argv)
    cfg = bench.perception_config(a.set)
    ids = a.scenes or [s for v in bench.split_scenes(a.split).values() for s in v]
    allrows = []
    for sid in ids:
        r = diagnose(sid, cfg)
        allrows += r["rows"]
        print(f"{sid}: gt {r['gt']} pred {r['pred']} matched {r['matched']}: " + "; ".join(
            f"{x['kind']} {x['name']} {x['cause']} ({x.get('where') or x.get('under')})" for x in r["rows"]),
            flush=True)
    missed = Counter((x["cause"] + ("" if x["support_found"] else ", no support"), x["where"])
                     for x in allrows if x["kind"] == "missed")
    extra = Counter((x["cause"], x["under"]) for x in allrows if x["kind"] == "extra")
    print("| kind | cause | where | count |\n|---|---|---|---|")
    for k, c in sorted(missed.items(), key=lambda t: -t[1]):
        print(f"| missed | {k[0]} | {k[1]} | {c} |")
    for k, c in sorted(extra.items(), key=lambda t: -t[1]):
        print(f"| extra | {k[0]} | {k[1]} | {c} |")
    if a.out:
        Path(a.out).write_text(json.dumps(allrows, indent=1))
    summary = {"missed": dict(Counter(x["cause"] for x in allrows if x["kind"] == "missed")),
               "extra": dict(Counter(x["cause"] for x in allrows if x["kind"] == "extra"))}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Which stage of the segmentation lost each missed object: a trace of its points through ``_segment``.

    python scripts/diagnose_segmentation.py --split dev --out diag.json
    python scripts/trace_misses.py diag.json [--set perception.key=value]

``diagnose_segmentation`` says what became of a missed object's points in the end (furniture, floor, another
object); this says where on the way: the stage functions that ``segment._segment`` calls are wrapped (the
trace only reads their arguments and results) and the object's downsampled points (the rendered point
labels, by voxel) followed through them. Per missed object (causes ``lost_furniture``, ``centre_off``,
``partial``, ``merged``):
- ``reported``: most of its points are in a reported object (its centre is off: a merge, a cut, the
  completion);
- ``support_band``: most of its points lie in a support's height band (taken as the support itself: a
  flat object inside the board's noise band);
- ``outside_search``: most of its points were never among a support's search candidates (no support found
  under it, or the support's seen outline ends short of it) and went to the floor search;
- ``wall_cells``: most of its candidates were removed as a panel passing the board (``_wall_cells``,
  ``_high_rim``);
- ``not_raised``: a candidate, but in no height-map component (under the noise threshold);
- ``furniture_component``: in a component over 3 times its own size (joined to a piece of furniture);
- ``rejected_component``: in a component of about its own size that a furniture rule or the reject test
  then turned down.
One line per object, then the counts; the last line is one JSON object.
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

CAUSES = ("lost_furniture", "centre_off", "partial", "merged")
WRAPPED = ("_wall_cells", "_high_rim", "_height_objects")


def _install(rec: list) -> None:
    import fallrisk_jax.perception.pipeline as pipeline
    import fallrisk_jax.perception.segment as segment

    for name in WRAPPED:
        f = getattr(segment, name)

        def g(*a, _f=f, _n=name, **k):
            out = _f(*a, **k)
            rec.append((_n, a, out))
            return out

        setattr(segment, name, g)
    seg = pipeline._segment

    def s(*a, **k):
        out = seg(*a, **k)
        rec.append(("_segment", a, out))
        return out

    pipeline._segment = s


def trace(sid: str, names: list[str], cfg, rec: list) -> list[dict]:
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.perception.pipeline import frame_stages, perceive_from_frame
    from fallrisk_jax.scene.spec import load_scene_json

    key, name = sid.split(":")
    root = bench.SETS[key]
    tn = [o.name for o in load_scene_json(root / "scenes" / f"{name}.json").objects]
    gt = np.load(root / "scans" / f"{name}_labels.npy")
    rec.clear()
    cl, fr, tm = frame_stages(load_input(root / "scans" / f"{name}.ply"), cfg.perception)
    perceive_from_frame(cl, fr, tm, cfg)
    g, nv = gt[cl.valid], len(fr.p)
    objs, sup_pt, is_floor, _ = next(out for n, _, out in rec if n == "_segment")
    in_obj = np.zeros(nv, bool)
    for c, _ in objs:
        in_obj[c] = True
    rows = []
    for nm in names:
        v = np.flatnonzero(np.bincount(cl.inv[g == tn.index(nm)], minlength=nv) > 0)
        cand = np.zeros(nv, bool)
        wall = np.zeros(nv, bool)
        comp_of = np.zeros(nv, np.int64)  # size of the largest support component holding the point
        for n, a, out in rec:
            if n in ("_wall_cells", "_high_rim"):
                cand[a[1]] = True
                wall[a[1][out]] = True
            elif n == "_height_objects" and a[2] != 0.0:  # a support's search (the floor's is at 0)
                for c in out:
                    comp_of[c] = np.maximum(comp_of[c], len(c))
        share = {"support_band": float(sup_pt[v].mean()), "floor": float(is_floor[v].mean()),
                 "in_object": float(in_obj[v].mean()), "candidate": float(cand[v].mean()),
                 "wall": float(wall[v].mean()), "in_component": float((comp_of[v] > 0).mean())}
        big = comp_of[v] > 3 * len(v)
        if share["in_object"] > 0.5:
            stage = "reported"
        elif share["support_band"] > 0.5:
            stage = "support_band"
        elif share["candidate"] < 0.5:
            stage = "outside_search"
        elif wall[v].sum() > 0.5 * cand[v].sum():
            stage = "wall_cells"
        elif share["in_component"] < 0.5:
            stage = "not_raised"
        elif big.mean() > 0.5:
            stage = "furniture_component"
        else:
            stage = "rejected_component"
        rows.append({"scene": sid, "name": nm, "points": int(len(v)), "stage": stage,
                     **{k: round(x, 2) for k, x in share.items()}})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("diag", help="the --out JSON of scripts/diagnose_segmentation.py")
    ap.add_argument("--set", action="append", default=[], help="perception.key=value")
    a = ap.parse_args(argv)
    from fallrisk_jax.config import Config

    pc = bench.perception_config(a.set)
    cfg = Config() if pc is None else Config(perception=pc)
    misses: dict = {}
    for x in json.loads(Path(a.diag).read_text()):
        if x["kind"] == "missed" and x["cause"] in CAUSES:
            misses.setdefault(x["scene"], []).append(x["name"])
    rec: list = []
    _install(rec)
    rows = []
    for sid, names in misses.items():
        for r in trace(sid, names, cfg, rec):
            rows.append(r)
            print(f"{r['scene']} {r['name']} ({r['points']} points): {r['stage']}  " +
                  " ".join(f"{k} {r[k]}" for k in ("support_band", "floor", "in_object", "candidate", "wall",
                                                  "in_component")), flush=True)
    counts = Counter(r["stage"] for r in rows)
    for k, n in counts.most_common():
        print(f"| {k} | {n} |")
    print(json.dumps({"stages": dict(counts), "objects": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

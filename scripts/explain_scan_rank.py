"""Which geometric quantity of the scan's objects costs the earthquake ranking most (issue 15).

    python scripts/explain_scan_rank.py --split dev      # oracle_dev 00-05 + oracle_dev2 00-09
    python scripts/explain_scan_rank.py --split val      # oracle_dev2 10-15 (report only)
    python scripts/explain_scan_rank.py --scenes dev:scene_00 [--set perception.key=value]

For each rendered room the scan is perceived and its objects matched one-to-one (``bench_segmentation``:
centre within 8 cm, Hungarian) with the room's primitive JSON (``oracle_dev*/scenes``). Per matched pair the
quantities the earthquake reads are compared, with the truth taken into the scan's engine frame (floor at z =
0, ``SceneSpec.to_input_frame`` inverted):
- ``mass`` (kg), ``height`` (m, the object's full height), ``com_height`` (m, its centre of mass over its
  support's top), ``half_width`` (m, the smaller half extent of its footprint), ``edge_dist`` (m, from the
  centre of mass to the nearest open, unwalled edge of its support's outline), ``support_z`` (m),
  ``friction``, ``shape`` (1 when the kinds differ).
Then each group of quantities is replaced, for every matched object, by the truth's, and the engine's 0.5 g
P(fall) re-scored; the Spearman of the pooled matched objects against the simulated P(fall) (MuJoCo truth) is
printed beside the scan's own and the primitives' own (the ceiling):
- ``mass``: the truth's mass; ``friction``: the object's and its support's friction;
- ``height``: height and centre-of-mass height (its footprint and position kept);
- ``footprint``: shape kind, footprint size and yaw (its height and position kept); ``shape_kind``: the kind
  only (a box becoming a cylinder gets the mean of its sides as diameter); ``footprint_size``: the size and
  yaw only (the scan's kind kept);
- ``position``: the object moved in xy so that its centre of mass is the truth's;
- ``support_outline``: its support's outline and walled edges (a surface of its own at the scan's height);
- ``all``: the object and its support as the truth has them.
``rank_gain`` is the Spearman after the swap minus the scan's: the rank loss that quantity explains. One
line per scene, the table, and the last line one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_segmentation as bench  # noqa: E402

SWAPS = ("mass", "friction", "height", "footprint", "shape_kind", "footprint_size", "position",
         "support_outline", "all")
QUANTITIES = ("mass", "height", "com_height", "half_width", "edge_dist", "support_z", "friction", "shape")


def _mass(o) -> float:
    return float(o.mass) if o.mass is not None else float(o.density * o.volume)


def _edge_dist(surf, xy: np.ndarray) -> float:
    """m from ``xy`` to the nearest open (unwalled) edge line of the surface's outline (inf: all walled or the
    floor; negative: outside)."""
    from fallrisk_jax.geom2d import edge_distances

    if surf.unbounded:
        return math.inf
    d = edge_distances(np.asarray(surf.polygon, float), xy[None])[0]
    open_ = ~np.asarray(surf.blocked, bool)
    return float(d[open_].min()) if open_.any() else math.inf


class _Frame:
    """Truth (input frame) -> the scan's engine frame."""

    def __init__(self, to_input: np.ndarray):
        self.m = np.linalg.inv(np.asarray(to_input, float))
        self.dyaw = math.atan2(self.m[1, 0], self.m[0, 0])

    def pt(self, x) -> np.ndarray:
        x = np.asarray(x, float)
        return self.m[:3, :3] @ x + self.m[:3, 3]

    def poly(self, poly: np.ndarray, z: float) -> np.ndarray:
        q = np.c_[np.asarray(poly, float), np.full(len(poly), z)] @ self.m[:3, :3].T + self.m[:3, 3]
        return q[:, :2]


def quantities(o, surf) -> dict:
    """The earthquake's geometric quantities of object ``o`` on surface ``surf`` (same frame)."""
    half = 0.5 * min(o.size[0], o.size[1])
    return {"mass": _mass(o), "height": float(o.size[2]), "com_height": float(o.com[2] - surf.z),
            "half_width": half, "edge_dist": _edge_dist(surf, np.asarray(o.com[:2], float)),
            "support_z": float(surf.z), "friction": float(o.friction), "shape": o.shape}


def _truth_in_frame(to, ts, fr: _Frame, z_shift: float):
    """The truth object ``to`` and its surface ``ts`` in the scan's engine frame, raised by ``z_shift``."""
    c = fr.pt(to.center) + [0, 0, z_shift]
    m = fr.pt(to.com) + [0, 0, z_shift]
    o = replace(to, center=tuple(map(float, c)), com=tuple(map(float, m)), yaw=float(to.yaw + fr.dyaw))
    s = replace(ts, z=float(ts.z + z_shift), polygon=fr.poly(ts.polygon, ts.z))
    return o, s


def swapped(spec, pairs, truth, what: str):
    """The scan's ``spec`` with quantity group ``what`` of each matched object (``pairs``: (truth index, scan
    index)) replaced by the truth's (module docstring)."""
    fr = _Frame(spec.to_input_frame)
    tsurf = {s.id: s for s in truth.surfaces}
    ssurf = {s.id: s for s in spec.surfaces}
    objects, surfaces = list(spec.objects), list(spec.surfaces)
    for a, b in pairs:
        o, to = objects[b], truth.objects[a]
        ts = tsurf[to.support]
        s = ssurf[o.support]
        # a stack: its support is an object (left as the scan has it)
        if (ts.on_object or s.on_object) and what not in ("mass", "friction"):
            continue
        t_o, t_s = _truth_in_frame(to, ts, fr, 0.0)
        if what == "mass":
            o = replace(o, mass=_mass(to))
        elif what == "friction":
            o = replace(o, friction=float(to.friction))
            if not s.unbounded:
                sid = f"truth_f:{o.name}"
                surfaces.append(replace(s, id=sid, friction=ts.friction))
                o = replace(o, support=sid)
        elif what == "height":
            base = s.z
            o = replace(o, size=(o.size[0], o.size[1], float(to.size[2])),
                        center=(o.center[0], o.center[1], float(base + to.size[2] / 2)),
                        com=(o.com[0], o.com[1], float(base + (to.com[2] - ts.z))))
        elif what == "footprint":
            o = replace(o, shape=to.shape, size=(float(to.size[0]), float(to.size[1]), o.size[2]),
                        yaw=t_o.yaw)
        elif what == "shape_kind":
            d = 0.5 * (o.size[0] + o.size[1])
            size = (d, d, o.size[2]) if to.shape != "box" and o.shape == "box" else o.size
            o = replace(o, shape=to.shape, size=size)
        elif what == "footprint_size":
            o = replace(o, size=(float(to.size[0]), float(to.size[1]), o.size[2]), yaw=t_o.yaw)
        elif what == "position":
            dx, dy = t_o.com[0] - o.com[0], t_o.com[1] - o.com[1]  # the whole object moved
            o = replace(o, center=(o.center[0] + dx, o.center[1] + dy, o.center[2]),
                        com=(t_o.com[0], t_o.com[1], o.com[2]))
        elif what == "support_outline":
            if not s.unbounded:
                sid = f"truth_s:{o.name}"
                surfaces.append(replace(s, id=sid, polygon=t_s.polygon, blocked=np.asarray(ts.blocked, bool),
                                        unbounded=ts.unbounded))
                o = replace(o, support=sid)
        elif what == "all":
            dz = s.z - ts.z if not s.unbounded else 0.0  # keep the scan's floor at 0
            t_o, t_s = _truth_in_frame(to, ts, fr, 0.0)
            sid = f"truth_a:{o.name}"
            if ts.unbounded:
                o = replace(t_o, name=o.name, support=o.support)
            else:
                surfaces.append(replace(t_s, id=sid, owner=s.owner))
                o = replace(t_o, name=o.name, support=sid)
            del dz
        objects[b] = o
    return replace(spec, objects=objects, surfaces=surfaces)


def scene_rows(sid: str, cfg) -> dict:
    from fallrisk_jax.scene.spec import load_scene_json

    key, name = sid.split(":")
    root = bench.SETS[key]
    truth = load_scene_json(root / "scenes" / f"{name}.json")
    _, spec, _, _ = bench._perceive(root / "scans" / f"{name}.ply", cfg)
    tc = np.array([o.com for o in truth.objects], float).reshape(-1, 3)
    d = bench._dist(tc, bench._centres(spec))
    pairs = bench.assign(d, d <= bench.CENTRE_TOL_M)
    sim = json.loads((root / "truth" / f"{name}.json").read_text())["fields"]["earthquake_0.5g"]
    out = {"scene": sid, "pairs": len(pairs), "gt": len(truth.objects), "p_sim": [], "p_prim": [],
           "p_scan": [], "swap": {w: [] for w in SWAPS}, "q_scan": [], "q_truth": [], "names": []}
    if not pairs:
        return out
    p_prim = bench._eq05(truth)
    p_scan = bench._eq05(spec)
    fr = _Frame(spec.to_input_frame)
    tsurf = {s.id: s for s in truth.surfaces}
    ssurf = {s.id: s for s in spec.surfaces}
    for a, b in pairs:
        out["names"].append(f"{sid}/{truth.objects[a].name}")
        out["p_sim"].append(float(sim[truth.objects[a].name]["p_fall"]))
        out["p_prim"].append(float(p_prim[a]))
        out["p_scan"].append(float(p_scan[b]))
        t_o, t_s = _truth_in_frame(truth.objects[a], tsurf[truth.objects[a].support], fr, 0.0)
        out["q_truth"].append(quantities(t_o, t_s))
        out["q_scan"].append(quantities(spec.objects[b], ssurf[spec.objects[b].support]))
    for w in SWAPS:
        pw = bench._eq05(swapped(spec, pairs, truth, w))
        out["swap"][w] = [float(pw[b]) for _, b in pairs]
    return out


def _rho(x, y) -> float | None:
    from scipy.stats import spearmanr

    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return round(float(spearmanr(x, y).statistic), 4)


def summarise(rows: list) -> dict:
    sim = [v for r in rows for v in r["p_sim"]]
    scan = [v for r in rows for v in r["p_scan"]]
    base = _rho(scan, sim)
    res = {"pairs": len(sim), "spearman_scan": base, "spearman_primitives": _rho([v for r in rows for v in
                                                                                    r["p_prim"]], sim)}
    qs = [q for r in rows for q in r["q_scan"]]
    qt = [q for r in rows for q in r["q_truth"]]
    table = []
    for q in QUANTITIES:
        if q == "shape":
            err = float(np.mean([a[q] != b[q] for a, b in zip(qs, qt, strict=True)]))
        else:
            e = [abs(a[q] - b[q]) for a, b in zip(qs, qt, strict=True)
                 if math.isfinite(a[q]) and math.isfinite(b[q])]
            err = float(np.median(e)) if e else None
        table.append({"quantity": q, "median_abs_err": None if err is None else round(err, 4)})
    swaps = []
    for w in SWAPS:
        rho = _rho([v for r in rows for v in r["swap"][w]], sim)
        swaps.append({"swap": w, "spearman": rho,
                      "rank_gain": None if rho is None or base is None else round(rho - base, 4)})
    res["errors"] = table
    res["swaps"] = swaps
    # the objects whose scan P(fall) is off the primitives' most (rank loss per object)
    from scipy.stats import rankdata

    prim = [v for r in rows for v in r["p_prim"]]
    names = [n for r in rows for n in r["names"]]
    if sim:
        rs, rp = rankdata(scan) / len(scan), rankdata(prim) / len(prim)
        worst = np.argsort(-np.abs(rs - rp))[:12]
        res["worst"] = [{"object": names[i], "p_scan": round(scan[i], 3), "p_prim": round(prim[i], 3),
                         "p_sim": round(sim[i], 3),
                         "scan": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in qs[i].items()},
                         "truth": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in qt[i].items()}}
                        for i in worst]
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="dev", help="dev, dev2 or val (rendered rooms)")
    ap.add_argument("--scenes", nargs="*", help="ids like dev:scene_00 dev2:scene_12")
    ap.add_argument("--set", action="append", default=[], help="perception.key=value")
    ap.add_argument("--dump", help="write the per-object rows (JSON) here")
    a = ap.parse_args(argv)
    cfg = bench.perception_config(a.set)
    ids = a.scenes or next(iter(bench.split_scenes(a.split).values()))
    rows = []
    for sid in ids:
        r = scene_rows(sid, cfg)
        rows.append(r)
        print(f"{sid}: matched {r['pairs']} of {r['gt']}", flush=True)
    res = summarise(rows)
    if a.dump:
        Path(a.dump).write_text(json.dumps(rows, default=str))
    print(f"pairs {res['pairs']}: Spearman scan {res['spearman_scan']}, "
          f"primitives {res['spearman_primitives']}")
    print("| quantity | median abs error (scan vs truth) |\n|---|---|")
    for t in res["errors"]:
        print(f"| {t['quantity']} | {t['median_abs_err']} |")
    print("| replaced by the truth's | Spearman | rank gain |\n|---|---|---|")
    for t in res["swaps"]:
        print(f"| {t['swap']} | {t['spearman']} | {t['rank_gain']} |")
    for w in res.get("worst", []):
        print("worst:", json.dumps(w))
    print(json.dumps({k: v for k, v in res.items() if k != "worst"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

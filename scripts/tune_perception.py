"""Choose PerceptionConfig settings by measurement: a small random search scored on the development rooms,
reported on the validation rooms.

    python scripts/tune_perception.py [--trials 8] [--budget-s 900] [--seed 0] [--knobs a,b,...]
        [--toml configs/perception_tuned.toml] [--table perception_tuning.md]

Development rooms: ``oracle_dev`` 00-05 + ``oracle_dev2`` 00-09 (``bench_segmentation --split dev``);
validation: ``oracle_dev2`` 10-15, only ever reported, and used once as a guard: the best development
setting is recommended as the default only when its validation F1 is not below the defaults'.

Trial 0 is the defaults; each later trial changes ``--changes`` (2) knobs drawn from ``--knobs`` to values
drawn from their grids (``GRID``). Score: F1 of centre-matched recall and precision on the development rooms
(objects matched within 8 cm, ``bench_segmentation``), ties broken by the median centre error. The frame
stages (clean, normals, gravity and floor) depend on none of the searched knobs (checked: the settings they
read are recorded), so they run once per room and are kept.

Writes the chosen settings as a ``[perception]`` TOML (only the changed keys) and a markdown table of every
trial; prints the table; the last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_segmentation as bench  # noqa: E402

# the knobs of the diagnosed failures (scripts/diagnose_segmentation.py): objects lost as furniture on shelf
# boards and chair seats, furniture pieces reported as objects, fragments; values around the defaults
GRID = {
    "min_support_extent": (0.22, 0.26, 0.3),
    "support_search": (0.08, 0.12, 0.16),
    "wallpiece_hug": (0.5, 0.6, 0.7, 0.8),
    "edge_hug": (0.6, 0.7, 0.8),
    "through_share": (0.35, 0.5, 0.65),
    "min_side_coverage": (0.1, 0.15, 0.2),
    "split_dz": (0.025, 0.03, 0.04),
    "fragment_gap": (0.02, 0.025, 0.035),
    "min_object_height": (0.006, 0.008, 0.01),
    "tall_structure_rise": (0.1, 0.15, 0.2),
    "big_share": (0.35, 0.5, 0.65),
    "stab_neck_share": (0.0, 0.35, 0.5),
    "stab_contact_points": (0, 5, 10),
}


def _scan(sid: str) -> Path:
    key, name = sid.split(":")
    return bench.SETS[key] / "scans" / f"{name}.ply"


class _Recorder:
    """A PerceptionConfig stand-in that records which settings are read."""

    def __init__(self, cfg):
        object.__setattr__(self, "_cfg", cfg)
        object.__setattr__(self, "read", set())

    def __getattr__(self, name):
        self.read.add(name)
        return getattr(self._cfg, name)


def frames(ids: list[str], knobs: list[str]) -> tuple[dict, set]:
    """Scene id -> (cloud, (cleaned, frame, timings)) with the default settings, and the settings read;
    stops (an error) as soon as one of ``knobs`` is read."""
    from fallrisk_jax.perception.config import PerceptionConfig
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.perception.pipeline import frame_stages

    out, read = {}, set()
    for sid in ids:
        cloud = load_input(_scan(sid))
        rec = _Recorder(PerceptionConfig())
        out[sid] = (cloud, frame_stages(cloud, rec))
        read |= rec.read
        clash = sorted(set(knobs) & read)
        if clash:
            raise SystemExit(f"error: {clash} are read by the frame stages (run once): search other knobs")
    return out, read


def score_rows(ids: list[str], cache: dict, cfg) -> dict:
    """``bench_segmentation.summarise`` of the rooms ``ids`` under ``cfg`` (frames from ``cache``)."""
    from fallrisk_jax.perception.pipeline import perceive_from_frame

    by_path = {str(_scan(sid)): sid for sid in ids}

    def fake_perceive(path, c):  # bench._perceive with the kept frame
        cloud, (cl, fr, tm) = cache[by_path[str(path)]]
        t = time.perf_counter()
        spec, seg = perceive_from_frame(cl, fr, tm, c)
        return cloud, spec, seg, time.perf_counter() - t

    orig = bench._perceive
    bench._perceive = fake_perceive
    try:
        rows = [bench.eval_rendered(sid, cfg, score=False) for sid in ids]
    finally:
        bench._perceive = orig
    s = bench.summarise(rows)
    s["f1"] = round(2 * s["recall"] * s["precision"] / max(s["recall"] + s["precision"], 1e-9), 4)
    return s


def main(argv=None) -> int:
    from fallrisk_jax.perception.config import PerceptionConfig

    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8, help="trials including the defaults (trial 0)")
    ap.add_argument("--changes", type=int, default=2, help="knobs changed per trial")
    ap.add_argument("--budget-s", type=float, default=900.0, help="stop starting trials after this long")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--knobs", default=",".join(GRID), help="comma-separated subset of GRID")
    ap.add_argument("--toml", default="perception_tuned.toml")
    ap.add_argument("--table", default="perception_tuning.md")
    a = ap.parse_args(argv)
    if not bench.SETS["dev2"].exists():
        print(json.dumps({"error": "no data at ../shared/data/oracle_dev2"}))
        return 1
    knobs = [k for k in a.knobs.split(",") if k]
    unknown = [k for k in knobs if k not in GRID]
    if unknown:
        raise SystemExit(f"error: no grid for {unknown}; choose among {', '.join(GRID)}")
    t0 = time.perf_counter()
    dev = bench.split_scenes("dev")["dev"]
    val = bench.split_scenes("val")["val"]
    cache, _ = frames(dev + val, knobs)
    base = PerceptionConfig()
    rng = np.random.default_rng(a.seed)
    types = {f.name: type(getattr(base, f.name)) for f in fields(base)}
    trials = []
    for t in range(a.trials):
        if t and time.perf_counter() - t0 > a.budget_s:
            break
        change = {}
        if t:
            for k in rng.choice(knobs, size=min(a.changes, len(knobs)), replace=False):
                opts = [v for v in GRID[k] if v != getattr(base, k)]
                change[str(k)] = types[k](opts[rng.integers(len(opts))])
        cfg = replace(base, **change)
        s = score_rows(dev, cache, cfg)
        trials.append({"trial": t, "change": change, "dev": s})
        print(f"trial {t} {change}: dev recall {s['recall']} precision {s['precision']} f1 {s['f1']} "
              f"centre {s['com_err_median_m']}", flush=True)
    best = max(trials, key=lambda r: (r["dev"]["f1"], -(r["dev"]["com_err_median_m"] or 1.0)))
    for r in ({t["trial"]: t for t in trials}[0], best):  # validation: the defaults and the chosen one only
        if "val" not in r:
            r["val"] = score_rows(val, cache, replace(base, **r["change"]))
    adopt = bool(best["change"]) and best["val"]["f1"] >= trials[0]["val"]["f1"]
    chosen = best["change"] if adopt else {}
    lines = ["| trial | change | dev recall | dev precision | dev F1 | dev centre (m) | val recall | "
             "val precision | val F1 |", "|---|---|---|---|---|---|---|---|---|"]
    for r in trials:
        v = r.get("val")
        ch = ", ".join(f"{k}={x}" for k, x in r["change"].items()) or "defaults"
        d = r["dev"]
        vs = f"{v['recall']} | {v['precision']} | {v['f1']} |" if v else "- | - | - |"
        lines.append(f"| {r['trial']} | {ch} | {d['recall']} | {d['precision']} | {d['f1']} "
                     f"| {d['com_err_median_m']} | {vs}")
    lines.append("")
    lines.append(f"Chosen: {chosen or 'the defaults'} (best on dev: trial {best['trial']}; "
                 + ("adopted: val F1 not lower)" if adopt else "not adopted: val F1 lower or no change)"))
    table = "\n".join(lines)
    toml = "[perception]\n" + "".join(f"{k} = {x!r}\n" for k, x in chosen.items())
    from fallrisk_jax.report.atomic import write_text_atomic

    write_text_atomic(Path(a.toml), toml)
    write_text_atomic(Path(a.table), table + "\n")
    print(table)
    print(json.dumps({"trials": len(trials), "best_trial": best["trial"], "chosen": chosen, "adopted": adopt,
                      "defaults": {"dev": trials[0]["dev"], "val": trials[0]["val"]},
                      "best": {"dev": best["dev"], "val": best["val"]},
                      "time_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The validator against the stored simulated truth: per scene and field, the MuJoCo Monte-Carlo P(fall)
(``validate.sim.simulate``, the reference disturbances of ``../shared/notes/physics-sim.md``) beside the
oracle's stored ``truth/scene_XX.json``.

    python scripts/validate_vs_truth.py ../shared/data/oracle_dev/scenes \\
        --fields earthquake_0.5g,wind_12 --trials 200 --workers 1 --cache OUT/cache

Inputs: scene JSON files or folders of them (``scene_*.json``); each scene's truth is
``<scene folder>/../truth/<scene file name>`` unless ``--truth DIR`` names the folder. Per field it reports
the share of objects whose two Wilson 95 % intervals overlap, the largest ``|p_sim - p_truth|`` and the object
where it occurs; the issue's bar is overlap >= 90 % and max difference <= 0.25 at equal trials. ``--cache
DIR`` keeps each (scene, field, trials, seed) result as JSON, so a wider run reuses the narrower one.
Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fallrisk_jax.report.atomic import write_json_atomic
from fallrisk_jax.scene.spec import load_scene_json
from fallrisk_jax.validate.sim import simulate


def scene_files(paths: list[str]) -> list[Path]:
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(p.glob("scene_*.json"))
        elif p.is_file():
            out.append(p)
        else:
            sys.exit(f"error: {p}: no such scene file or folder")
    if not out:
        sys.exit("error: no scene_*.json found in " + ", ".join(paths))
    return out


def truth_of(scene: Path, truth_dir: str | None) -> dict:
    t = (Path(truth_dir) if truth_dir else scene.parent.parent / "truth") / scene.name
    if not t.is_file():
        sys.exit(f"error: {scene}: no truth file {t}; give its folder with --truth DIR")
    return json.loads(t.read_text())["fields"]


def run_one(scene: Path, field: str, trials: int, seed: int, workers: int, cache: Path | None,
            cached_only: bool = False) -> tuple:
    key = cache / f"{scene.parent.parent.name}_{scene.stem}_{field}_{trials}_{seed}.json" if cache else None
    if key is not None and key.is_file():
        doc = json.loads(key.read_text())
        return {k: tuple(v) for k, v in doc["objects"].items()}, doc["wall_s"]
    if cached_only:
        return None, 0.0
    spec = load_scene_json(scene)
    t0 = time.perf_counter()
    res = simulate(spec, field, trials, seed, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    if key is not None:
        key.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(key, {"scene": str(scene.name), "field": field, "trials": trials, "seed": seed,
                                "wall_s": wall, "objects": {k: list(v) for k, v in res.items()}})
    return res, wall


def compare(res: dict, truth: dict) -> list[dict]:
    rows = []
    for name, (p, lo, hi, _pt) in res.items():
        t = truth.get(name)
        if t is None:
            continue
        tlo, thi = t["ci95"]
        rows.append({"object": name, "p_sim": p, "ci_sim": [lo, hi], "p_truth": t["p_fall"],
                     "ci_truth": [tlo, thi], "overlap": not (hi < tlo or thi < lo),
                     "diff": p - t["p_fall"]})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="+", help="scene JSON files or folders of scene_*.json")
    ap.add_argument("--fields", default="earthquake_0.5g,earthquake_0.7g,wind_12")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--truth", default=None, help="folder of the truth files (default: ../truth beside them)")
    ap.add_argument("--cache", default=None, help="folder keeping each (scene, field) result")
    ap.add_argument("--rows", action="store_true", help="print every object, not only the disagreeing ones")
    ap.add_argument("--cached-only", action="store_true",
                    help="only summarise what --cache holds; (scene, field) pairs not simulated yet are left "
                    "out")
    a = ap.parse_args(argv)
    if a.cached_only and not a.cache:
        sys.exit("error: --cached-only needs --cache DIR")
    fields = [f for f in a.fields.split(",") if f]
    cache = Path(a.cache) if a.cache else None
    summary = {"trials": a.trials, "seed": a.seed, "fields": {}}
    per_field = {f: [] for f in fields}
    wall = dict.fromkeys(fields, 0.0)
    for scene in scene_files(a.scenes):
        truth = truth_of(scene, a.truth)
        for f in fields:
            if f not in truth:
                sys.exit(f"error: {scene}: its truth has no field {f!r} (it has {', '.join(sorted(truth))})")
            res, w = run_one(scene, f, a.trials, a.seed, a.workers, cache, a.cached_only)
            if res is None:
                continue
            wall[f] += w
            rows = compare(res, truth[f])
            for r in rows:
                r["scene"] = f"{scene.parent.parent.name}/{scene.stem}"
            per_field[f] += rows
            ok = sum(r["overlap"] for r in rows)
            print(f"{scene.parent.parent.name}/{scene.stem} {f:<16} overlap {ok}/{len(rows)}  "
                  f"max|diff| {max(abs(r['diff']) for r in rows):.3f}  ({w:.0f} s)", flush=True)
            for r in rows:
                if a.rows or not r["overlap"] or abs(r["diff"]) > 0.25:
                    lo, hi = r["ci_sim"]
                    print(f"    {r['object']:<16} sim {r['p_sim']:.3f} [{lo:.3f},{hi:.3f}]"
                          f"  truth {r['p_truth']:.3f} [{r['ci_truth'][0]:.3f},{r['ci_truth'][1]:.3f}]"
                          f"{'' if r['overlap'] else '  NO OVERLAP'}")
    print()
    print(f"{'field':<16} {'scenes':>6} {'objects':>7} {'overlap':>8} {'max|diff|':>9} {'mean diff':>9}  "
          f"worst")
    for f in fields:
        rows = per_field[f]
        n = len(rows)
        if not n:
            continue
        worst = max(rows, key=lambda r: abs(r["diff"]))
        share = sum(r["overlap"] for r in rows) / n
        mean = sum(r["diff"] for r in rows) / n
        n_sc = len({r["scene"] for r in rows})
        print(f"{f:<16} {n_sc:>6} {n:>7} {share:>8.1%} {abs(worst['diff']):>9.3f} {mean:>+9.3f}  "
              f"{worst['scene']}/{worst['object']} (sim {worst['p_sim']:.3f}, truth {worst['p_truth']:.3f})")
        summary["fields"][f] = {"scenes": n_sc, "objects": n, "overlap_share": round(share, 4),
                                "max_abs_diff": round(abs(worst["diff"]), 4), "mean_diff": round(mean, 4),
                                "worst": f"{worst['scene']}/{worst['object']}",
                                "passes": share >= 0.9 and abs(worst["diff"]) <= 0.25,
                                "sim_wall_s": round(wall[f], 1)}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

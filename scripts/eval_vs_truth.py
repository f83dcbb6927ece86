"""The engine's p_fall against the stored MuJoCo truth (issue 11's metrics), per field, on one split.

    PYTHONPATH=. python scripts/eval_vs_truth.py --split dev [--params params.json] [--config cfg.toml]
        [--data ../shared/data] [--fields earthquake_0.3g,earthquake_0.5g,earthquake_0.7g,wind_12]

Splits: ``dev`` = oracle_dev (all scenes) + oracle_dev2 scenes 00-09 (the only data to tune on), ``val`` =
oracle_dev2 scenes 10-15 (report only). Per field: ``recall`` (share of the objects with simulated
P(fall) >= 0.2 that the engine flags, flag = ``p_fall >= risk.flag_p_fall`` as in risk.json), ``precision``
(share of the flagged ones whose simulated P(fall) >= 0.1), ``mean_abs`` (mean |p_engine - p_sim|),
``spearman``, ``auc_0.2`` (label P >= 0.2), ``auc_0`` (label P > 0), ``mean_engine`` / ``mean_sim``.
``--dump CSV`` writes one row per object (scene, object, field, p_engine, p_sim, p_topple_sim).
Last line: one JSON object ``{"split": ..., "fields": {field: metrics}}``.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params
from fallrisk_jax.engine.pipeline import score_batch, stack_scenes
from fallrisk_jax.fitting import metrics
from fallrisk_jax.fitting.calibrate import load_params_json
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import load_scene_json

CASES = {  # truth field -> (engine field, physical params)
    "earthquake_0.3g": ("earthquake", {"pga_g": 0.3}),
    "earthquake_0.5g": ("earthquake", {"pga_g": 0.5}),
    "earthquake_0.7g": ("earthquake", {"pga_g": 0.7}),
    "wind_12": ("wind", {"wind_speed_ms": 12.0}),
}
SPLITS = {  # split -> [(data folder, scene indices or None for all)]
    "dev": [("oracle_dev", None), ("oracle_dev2", range(0, 10))],
    "val": [("oracle_dev2", range(10, 16))],
}


def split_files(data: Path, split: str) -> list[Path]:
    out = []
    for folder, idx in SPLITS[split]:
        files = sorted((data / folder / "scenes").glob("scene_*.json"))
        if idx is not None:
            files = [f for f in files if int(f.stem.split("_")[-1]) in set(idx)]
        out.extend(files)
    return out


def field_metrics(ours: np.ndarray, sim: np.ndarray, flag: float) -> dict[str, float]:
    flagged = ours >= flag
    pos = sim >= 0.2
    return {
        "n": int(len(ours)),
        "recall": float(np.mean(flagged[pos])) if pos.any() else float("nan"),
        "precision": float(np.mean(sim[flagged] >= 0.1)) if flagged.any() else float("nan"),
        "n_sim_0.2": int(pos.sum()),
        "n_flagged": int(flagged.sum()),
        "mean_abs": float(np.mean(np.abs(ours - sim))),
        "spearman": metrics.spearman(ours, sim),
        "auc_0.2": metrics.auc(pos, ours),
        "auc_0": metrics.auc(sim > 0, ours),
        "mean_engine": float(np.mean(ours)),
        "mean_sim": float(np.mean(sim)),
    }


def evaluate(split: str, data: Path, params_path: str | None = None, config: str | None = None,
             fields: list[str] | None = None, dump: str | None = None) -> dict:
    cfg = load_config(config)
    files = split_files(data, split)
    specs = [load_scene_json(f) for f in files]
    truth = [json.loads((f.parent.parent / "truth" / f.name).read_text())["fields"] for f in files]
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = stack_scenes([build_scene(s, cfg, shapes) for s in specs])
    base = load_params_json(params_path, cfg) if params_path else init_params(cfg)
    out, rows = {}, []
    for name in fields or list(CASES):
        field, phys = CASES[name]
        res = score_batch(scenes, from_physical(phys, base=base), cfg, (field,))[field]
        p = np.asarray(res.p_fall)
        ours, sim = [], []
        for b, (spec, t) in enumerate(zip(specs, truth, strict=True)):
            for i, o in enumerate(spec.objects):
                ours.append(float(p[b, i]))
                sim.append(t[name][o.name]["p_fall"])
                rows.append((spec.name, o.name, name, ours[-1], sim[-1], t[name][o.name]["p_topple"]))
        out[name] = field_metrics(np.array(ours), np.array(sim), cfg.risk.flag_p_fall)
    if dump:
        with open(dump, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["scene", "object", "field", "p_engine", "p_sim", "p_topple_sim"])
            w.writerows(rows)
    return {"split": split, "n_scenes": len(specs), "fields": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--split", choices=sorted(SPLITS), required=True)
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--params", default=None)
    ap.add_argument("--config", default=None)
    ap.add_argument("--fields", default=",".join(CASES))
    ap.add_argument("--dump", default=None)
    a = ap.parse_args()
    r = evaluate(a.split, Path(a.data), a.params, a.config, a.fields.split(","), a.dump)
    for name, m in r["fields"].items():
        print(f"{name:16s} " + " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                        for k, v in m.items()))
    rounded = {k: {kk: round(vv, 4) for kk, vv in m.items()} for k, m in r["fields"].items()}
    print(json.dumps({"split": r["split"], "n_scenes": r["n_scenes"], "fields": rounded}))


if __name__ == "__main__":
    main()

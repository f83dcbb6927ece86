"""The Physion towers experiment (``fallrisk physion``): the push model (``physion.push``) fitted to human
judgments of "will the red cap hit the yellow zone", with held-out predictions by k-fold cross-validation.

The cap reaches the zone (5 m x 5 m: anywhere it can land) when any interface of its tower gives way:
``p_cap = 1 - prod_i (1 - p_i)`` (``calibrate.any_of``). The fit is ``calibrate.fit_model`` over
``(Params, Perception)`` (``push.SPACE``); notes on the model's variants are in ``calib/physion.md``.
"""
from __future__ import annotations

import argparse
import csv
import math
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fallrisk_jax.config import Config, load_config
from fallrisk_jax.engine.pipeline import stack_scenes
from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting import calibrate, metrics
from fallrisk_jax.fitting.rankings import Judgment
from fallrisk_jax.physion.push import SPACE, PushBatch, PushModel, init_theta, push_info
from fallrisk_jax.physion.stimuli import PhysionStimulus, load_physion
from fallrisk_jax.report.atomic import atomic_path, write_json_atomic
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes

PHYSION_OVERRIDES = {"grid.voxel_size_m": 0.5, "grid.round_cells": 1}  # the push field needs no occupancy


def physion_config(path=None) -> Config:
    return load_config(path, PHYSION_OVERRIDES)


def build_batch(stims: list[PhysionStimulus], cfg: Config) -> PushBatch:
    """The stimuli's device scenes, padded to common shapes, with their push inputs (stacked)."""
    sh = common_shapes([needed_shapes(s.spec, cfg) for s in stims])
    scenes = stack_scenes([build_scene(st.spec, cfg, sh) for st in stims])
    pushes = [push_info(st, sh.K, cfg.physics.gravity) for st in stims]
    return PushBatch(scenes, jax.tree_util.tree_map(lambda *x: jnp.stack(x), *pushes))


@partial(jax.jit, static_argnames="model")
def _run(theta, batch, model):
    return model(theta, batch)


def interface_p_batch(theta, batch: PushBatch, cfg: Config) -> np.ndarray:
    """Host ``[B, K]`` interface p of every stimulus (compiled once per config and padded shape)."""
    return np.asarray(_run(theta, batch, PushModel(cfg)))


def physion_judgments(stims) -> list[Judgment]:
    return [Judgment(s.name, None, s.human_p_yes, s.c) for s in stims]


DEFAULT_FIT = ("motion_scale", "friction_scale", "mass_scale", "tau", "speed_noise", "position_noise_m")


def run_cv(stims, cfg: Config, folds: int = 5, fit_names=DEFAULT_FIT,
           steps: int = 40, seed: int = 0, progress: bool = False, method: str = "lbfgs") -> dict:
    """Fit on k-1 folds, predict the held-out fold; returns predictions, folds and per-fold params."""
    model = PushModel(cfg)
    names = [s.name for s in stims]
    scenes = build_batch(stims, cfg)
    data = calibrate.encode([], physion_judgments(stims), names, {n: [o.name for o in s.spec.objects]
                                                                  for n, s in zip(names, stims, strict=True)})
    fold = calibrate.fold_of(names, folds, seed)
    theta0 = init_theta(cfg)
    pred = np.zeros(len(stims))
    per_fold = []
    npair = data.pair_w.shape[0]
    for k in range(folds):
        train = fold != k
        train_data = calibrate.with_weights(data, np.zeros(npair), train)
        pk, losses = calibrate.fit_model(theta0, model, scenes, train_data, list(fit_names), SPACE, steps,
                                         lr=0.1, progress=progress, desc=f"physion fold {k + 1}/{folds}",
                                         method=method)
        pr = calibrate.predictions_of(interface_p_batch(pk, scenes, cfg), data)["p_judgment"]
        pred[~train] = pr[~train]
        per_fold.append({n: SPACE.to_physical(pk)[n] for n in fit_names} | {"final_loss": min(losses)})
    return {"p_model": pred, "fold": fold, "per_fold": per_fold}


def summarize(stims, p_model) -> dict:
    hp = np.array([s.human_p_yes for s in stims])
    lab = np.array([s.target_hit_zone_label for s in stims])
    corr = np.array([s.correct for s in stims])
    n = np.array([s.c for s in stims])
    sh = metrics.binomial_split_half(hp, n)
    return {
        "n_stimuli": len(stims),
        "pearson_human": metrics.pearson(p_model, hp),
        "spearman_human": metrics.spearman(p_model, hp),
        "accuracy_model": float(np.mean((p_model >= 0.5) == lab)),
        "accuracy_human": float(np.mean(corr)),
        "auc_model": metrics.auc(lab, p_model) if 0 < lab.sum() < lab.size else float("nan"),
        "auc_human": metrics.auc(lab, hp) if 0 < lab.sum() < lab.size else float("nan"),
        "noise_ceiling_pearson": float(math.sqrt(max(sh["reliability"], 0.0))),
        "split_half_reliability": sh["reliability"],
        "targets": {"pearson": 0.85, "accuracy": 0.763},
    }


def physion_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="fallrisk physion", description="fit the push field to Physion towers")
    ap.add_argument("dir", nargs="?", default=None, help="physion_towers folder (human_by_stim.csv, "
                                                         "geometry_objects.csv)")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--out", required=True)
    ap.add_argument("--fit", default=",".join(DEFAULT_FIT))
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--method", choices=("lbfgs", "adam"), default="lbfgs")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N stimuli (quick runs)")
    ap.add_argument("--friction", default="static", choices=("static", "dynamic", "mean"))
    ap.add_argument("--seed", type=int, default=0, help="seed of the fold assignment (robustness checks)")
    a = ap.parse_args(argv)
    if a.folds < 2:
        raise InputError("--folds must be >= 2 (held-out predictions need a fold to hold out)")
    stims = load_physion(a.dir, friction=a.friction)
    if a.limit:
        stims = stims[:a.limit]
    if len(stims) < a.folds:
        raise InputError(f"--folds {a.folds}: only {len(stims)} stimuli")
    fit_names = [n.strip() for n in a.fit.split(",") if n.strip()]
    SPACE.check(fit_names)
    cfg = physion_config()
    res = run_cv(stims, cfg, a.folds, fit_names, a.steps, seed=a.seed, progress=True, method=a.method)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "predictions.csv") as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["stim_name", "p_model", "fold"])
        for s, p, f in zip(stims, res["p_model"], res["fold"], strict=True):
            w.writerow([s.name, f"{p:.6f}", int(f)])
    summ = summarize(stims, res["p_model"])
    summ["per_fold_params"] = res["per_fold"]
    summ["fit"] = fit_names
    write_json_atomic(out / "summary.json", summ, indent=2)
    from fallrisk_jax.report.figures import roc_figure, scatter_model_human, split_half_figure
    hp = np.array([s.human_p_yes for s in stims])
    lab = np.array([s.target_hit_zone_label for s in stims])
    scatter_model_human(res["p_model"], hp, out / "model_vs_human.png", "Physion towers (held-out)")
    if 0 < lab.sum() < lab.size:
        roc_figure(lab, {"model": res["p_model"], "human": hp}, out / "roc.png")
    split_half_figure(hp, [s.c for s in stims], out / "split_half.png")
    print(f"Physion towers, {len(stims)} stimuli, {a.folds}-fold held-out: "
          f"Pearson {summ['pearson_human']:.3f} "
          f"Spearman {summ['spearman_human']:.3f} accuracy {summ['accuracy_model']:.3f} "
          f"(human {summ['accuracy_human']:.3f}; noise ceiling r {summ['noise_ceiling_pearson']:.3f}; "
          f"targets r >= 0.85, acc >= 0.763)")
    return 0

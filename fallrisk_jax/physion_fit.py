"""Physion towers: the probe ball's push as a disturbance field, fitted to human judgments (``fallrisk physion``).

Field ``"push"`` (registered in ``fields.FIELDS``).  The push is an impulse: TDW's force commands act at once
(only ``add_constant_force`` accelerates gradually) and the Physion controller samples ``F = probe mass x
force_scale``, so ``v0 = |F| / m_b`` is 0.6-15 m/s in the data; a force for one 0.01 s step would give
0.006-0.15 m/s, too slow to reach the tower (~0.5 m away) in the 1.5 s clip, let alone topple the 40 % that fall.
The ball starts ~1 m out on the zone pad and slides (friction: the mean of the two dynamic coefficients, PhysX's
default combine), spinning up, until it rolls at ``5/7 v0``; its speed where it meets the near face of the block
hit is ``impact_speed`` (times ``Params.motion_scale``).  It hits block ``k``, the block whose height range holds
the ball's centre, at that height; the restitution is the mean of the ball's and block's bounciness.

For every interface ``i`` of the stack (the base of object ``i``) the part above it, ``U_i``
(objects ``i..top``), is treated as one rigid body (mass ``M_i``, centre ``C_i``, inertia ``I_i``):

* ``k`` in ``U_i`` (the blow lands on ``U_i``): sliding gets the free-body translation work ``J^2 / 2 M_i`` of
  ``physics.impact_work`` (lever 0); tipping about the far base edge gets ``(J_p a)^2 / 2 I_pivot`` where
  ``a`` is the blow's height above the interface and ``J_p`` the impulse against the pivot-constrained effective
  mass ``I_pivot / a^2`` (restitution ``e`` from the data in both);
* ``k`` below ``U_i``: the part under it jumps to ``V = J_k / M_k`` (``U_k`` knocked as a whole), so ``U_i``
  slips with relative energy ``M_i V^2 / 2`` and rocks with ``(M_i h_i V)^2 / 2 I_pivot`` (the earthquake
  field's base-jerk rocking).

Barriers of ``U_i``: sliding ``mu_i M_i g s_i`` (``s_i``: the exit distance of object ``i``), tipping
``M_i g (sqrt(d^2 + h^2) - h)`` with the pivot lever ``d`` measured from ``C_i``.  The Load is expressed as
``(work / composite barrier) x object i's own barrier`` (as the wind field does), so ``risk.evaluate`` gives
``p_fall_i = P(U_i leaves at interface i)``.  The cap lands off its support (into the zone) when any interface
fails: ``p_cap = 1 - prod_i (1 - p_fall_i)`` (``calibrate.stimulus_p``).

The push data ride beside the device scene in ``PushScene`` (``Scene``'s three fields plus ``push``): the core
``Scene`` has no slot for per-scene field inputs (see the report to the lead).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import calibrate, metrics
from .config import Config, load_config
from .errors import InputError
from .fields import Load, register_field
from .params import init_params, to_physical
from .physics import Geometry, barriers, directions, impact_work, safe_sqrt
from .physion import PhysionStimulus, load_physion
from .rankings import Judgment
from .scene import Grid, Objects, Surfaces, build_scene, common_shapes, needed_shapes


class PushInfo(NamedTuple):
    probe_mass: jax.Array  # []
    speed: jax.Array  # [] m/s at impact, before motion_scale
    direction: jax.Array  # [2] unit horizontal
    hit_z: jax.Array  # [] height of the blow
    hit: jax.Array  # [K] one-hot: the block hit
    member: jax.Array  # [K, K] member[i, j]: object j is in U_i (j stands on i, directly or not, or j == i)
    restitution: jax.Array  # [] of the ball on the block hit: PhysX's default combine, the mean bounciness


class PushScene(NamedTuple):
    objects: Objects
    surfaces: Surfaces
    grid: Grid
    push: PushInfo


def rolling_mu(p) -> float:
    """Sliding friction between the probe and what it rolls on: PhysX's default combine, the average of the two
    dynamic coefficients (0 where the stimulus has no floor pad: no loss)."""
    if not math.isfinite(p.floor_friction):
        return 0.0
    return 0.5 * (p.probe_friction + p.floor_friction)


def approach_distance(st: PhysionStimulus, k: int, u) -> float:
    """How far the ball's centre travels along ``u`` before its surface meets the near face of object ``k``."""
    o = st.spec.objects[k]
    u = np.asarray(u, float)
    if o.shape == "box":
        c, s = math.cos(o.yaw), math.sin(o.yaw)
        half = 0.5 * (abs(c * u[0] + s * u[1]) * o.size[0] + abs(-s * u[0] + c * u[1]) * o.size[1])
    else:
        half = 0.5 * o.size[0]
    face = float(np.dot(np.asarray(o.center[:2]), u)) - half
    return max(face - float(np.dot(np.asarray(st.push.probe_pos[:2]), u)) - st.push.probe_radius, 0.0)


def impact_speed(v0: float, mu: float, dist: float, g: float = 9.81) -> float:
    """Speed of a solid ball pushed through its centre (no spin) after ``dist`` m on a floor of friction ``mu``.

    It first slides, decelerating at ``mu g`` while friction spins it up, until it rolls without slipping at
    ``5/7 v0`` (after ``12 v0^2 / 49 mu g`` m); it then rolls on at constant speed (no rolling resistance in
    PhysX; the probe's drag is 0 in the Physion controllers)."""
    if mu <= 0.0 or dist <= 0.0:
        return v0
    if dist >= 12.0 * v0 * v0 / (49.0 * mu * g):
        return 5.0 * v0 / 7.0
    return math.sqrt(max(v0 * v0 - 2.0 * mu * g * dist, 0.0))


def push_info(st: PhysionStimulus, K: int, gravity: float = 9.81) -> PushInfo:
    spec = st.spec
    n = len(spec.objects)
    names = [o.name for o in spec.objects]
    member = np.zeros((K, K), np.float32)
    for j, o in enumerate(spec.objects):  # walk j's support chain down: j is in U_i for every i on it
        cur, seen = j, set()
        while cur is not None and cur not in seen:
            seen.add(cur)
            member[cur, j] = 1.0
            sup = spec.objects[cur].support
            cur = names.index(sup) if sup in names else None
    F = np.asarray(st.push.force[:2], float)
    u = F / max(np.linalg.norm(F), 1e-12)
    hz = float(st.push.probe_pos[2])  # the ball's centre: the blow on a vertical face lands at its height
    lo = np.array([o.center[2] - o.size[2] / 2 for o in spec.objects])
    hi = np.array([o.center[2] + o.size[2] / 2 for o in spec.objects])
    inside = np.flatnonzero((lo <= hz) & (hz <= hi))
    k = int(inside[0]) if inside.size else int(np.argmin(np.minimum(abs(lo - hz), abs(hi - hz))))
    v0 = float(np.linalg.norm(st.push.force)) / st.push.probe_mass  # impulse (N s) / mass
    speed = impact_speed(v0, rolling_mu(st.push), approach_distance(st, k, u), gravity)
    hit = np.zeros(K, np.float32)
    hit[k] = 1.0
    e = 0.5 * (st.push.probe_bounciness + float(st.blocks[k]["bounciness"])) if k < len(st.blocks) else 0.5
    del n
    return PushInfo(jnp.asarray(st.push.probe_mass, jnp.float32), jnp.asarray(speed, jnp.float32),
                    jnp.asarray(u, jnp.float32), jnp.asarray(hz, jnp.float32), jnp.asarray(hit),
                    jnp.asarray(member), jnp.asarray(e, jnp.float32))


def push(scene: PushScene, geom: Geometry, params, cfg: Config) -> Load:
    obj, pu = scene.objects, scene.push
    g = cfg.physics.gravity
    D = cfg.physics.n_directions
    u = directions(D, obj.com.dtype)  # [D, 2]
    m = geom.mass * obj.valid
    W = pu.member * m[None, :]  # [K(i), K(j)]
    M = jnp.maximum(W.sum(1), 1e-9)  # [K]
    C = (W @ obj.com) / M[:, None]  # [K, 3]
    x = obj.com[:, :2] @ u.T  # [K(j), D] along each direction
    X = C[:, :2] @ u.T  # [K(i), D]
    dz = obj.com[None, :, 2] - C[:, None, 2]  # [i, j]
    dx = x[None, :, :] - X[:, None, :]  # [i, j, D]
    I = jnp.sum(W[..., None] / jnp.maximum(m, 1e-9)[None, :, None]
                * (geom.inertia[None, :, None] + m[None, :, None] * (dx ** 2 + dz[..., None] ** 2)), axis=1)
    I = jnp.maximum(I, 1e-9)  # [K, D]
    h = jnp.maximum(C[:, 2] - obj.base_z, 1e-4)[:, None]  # [K, 1]
    shift = (obj.com[:, :2] - C[:, :2]) @ u.T  # [K, D]
    d = jnp.clip(geom.d_tip + shift, 1e-4, None)
    s = geom.s_exit
    i_piv = I + M[:, None] * (d ** 2 + h ** 2)
    v = pu.speed * params.motion_scale
    e = pu.restitution
    mb = pu.probe_mass
    # blow on U_i (k in U_i)
    w_tr, _ = impact_work(mb, v, M, jnp.zeros_like(M), I[:, 0], e)  # [K]
    arm = jnp.maximum(pu.hit_z - obj.base_z, 1e-4)[:, None]
    j_p = (1.0 + e) * v / (1.0 / mb + arm ** 2 / i_piv)
    w_tip_a = (j_p * arm) ** 2 / (2.0 * i_piv)
    # base jerk from below (k below U_i)
    Mk = jnp.sum(pu.hit * M)
    Vk = (1.0 + e) * v / (1.0 / mb + 1.0 / Mk) / Mk
    w_sl_b = 0.5 * M * Vk ** 2
    w_tip_b = (M[:, None] * h * Vk) ** 2 / (2.0 * i_piv)
    on = (pu.member @ pu.hit) > 0  # [K]: k in U_i
    w_slide = jnp.where(on, w_tr, w_sl_b)[:, None]
    w_tip = jnp.where(on[:, None], w_tip_a, w_tip_b)
    b_slide = geom.friction[:, None] * M[:, None] * g * s
    b_tip = M[:, None] * g * (safe_sqrt(d ** 2 + h ** 2) - h)
    own = barriers(geom, g)
    ws = w_slide / jnp.maximum(b_slide, 1e-12) * own.slide
    wt = w_tip / jnp.maximum(b_tip, 1e-12) * own.tip
    # the push acts along one direction: all weight on the nearest direction bin
    wd = jax.nn.one_hot(jnp.argmax(u @ pu.direction), D, dtype=ws.dtype)
    weight = jnp.broadcast_to(wd[None, :, None], ws.shape + (1,))
    return Load(weight, ws[..., None], wt[..., None])


register_field("push", push)

PHYSION_OVERRIDES = {"grid.voxel_size_m": 0.5, "grid.round_cells": 1}  # the push field needs no occupancy


def physion_config(path=None) -> Config:
    return load_config(path, PHYSION_OVERRIDES)


def build_batch(stims: list[PhysionStimulus], cfg: Config) -> PushScene:
    sh = common_shapes([needed_shapes(s.spec, cfg) for s in stims])
    out = []
    for st in stims:
        sc = build_scene(st.spec, cfg, sh)
        out.append(PushScene(sc.objects, sc.surfaces, sc.grid, push_info(st, sh.K, cfg.physics.gravity)))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *out)


def physion_judgments(stims) -> list[Judgment]:
    return [Judgment(s.name, None, s.human_p_yes, s.c) for s in stims]


def run_cv(stims, cfg: Config, folds: int = 5, fit_names=("motion_scale", "friction_scale", "tau"),
           steps: int = 40, seed: int = 0, progress: bool = False, method: str = "lbfgs") -> dict:
    """Fit on k-1 folds, predict the held-out fold; returns predictions, folds and per-fold params."""
    fields = ("push",)
    names = [s.name for s in stims]
    scenes = build_batch(stims, cfg)
    data = calibrate.encode([], physion_judgments(stims), names, {n: [o.name for o in s.spec.objects]
                                                                  for n, s in zip(names, stims)})
    fold = calibrate.fold_of(names, folds, seed)
    p0 = init_params(cfg)
    pred = np.zeros(len(stims))
    per_fold = []
    npair = data.pair_w.shape[0]
    for k in range(folds):
        train = fold != k
        pk, losses = calibrate.fit(p0, scenes, calibrate.with_weights(data, np.zeros(npair), train), cfg, fields,
                                   list(fit_names), steps, lr=0.1, progress=progress,
                                   desc=f"physion fold {k + 1}/{folds}", method=method)
        pr = calibrate.predictions(pk, scenes, data, cfg, fields)["p_judgment"]
        pred[~train] = pr[~train]
        per_fold.append({n: to_physical(pk)[n] for n in fit_names} | {"final_loss": losses[-1]})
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
    ap.add_argument("dir", nargs="?", default=None, help="physion_towers folder (default: the shared data)")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--out", required=True)
    ap.add_argument("--fit", default="motion_scale,friction_scale,tau")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--method", choices=("lbfgs", "adam"), default="lbfgs")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N stimuli (quick runs)")
    ap.add_argument("--friction", default="static", choices=("static", "dynamic", "mean"))
    a = ap.parse_args(argv)
    if a.folds < 2:
        raise InputError("--folds must be >= 2 (held-out predictions need a fold to hold out)")
    stims = load_physion(a.dir, friction=a.friction)
    if a.limit:
        stims = stims[:a.limit]
    if len(stims) < a.folds:
        raise InputError(f"--folds {a.folds}: only {len(stims)} stimuli")
    fit_names = [n.strip() for n in a.fit.split(",") if n.strip()]
    calibrate.fit_mask(fit_names)
    cfg = physion_config()
    res = run_cv(stims, cfg, a.folds, fit_names, a.steps, progress=True, method=a.method)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "predictions.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["stim_name", "p_model", "fold"])
        for s, p, f in zip(stims, res["p_model"], res["fold"]):
            w.writerow([s.name, f"{p:.6f}", int(f)])
    summ = summarize(stims, res["p_model"])
    summ["per_fold_params"] = res["per_fold"]
    summ["fit"] = fit_names
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    from .figures import roc_figure, scatter_model_human, split_half_figure
    hp = np.array([s.human_p_yes for s in stims])
    lab = np.array([s.target_hit_zone_label for s in stims])
    scatter_model_human(res["p_model"], hp, out / "model_vs_human.png", "Physion towers (held-out)")
    if 0 < lab.sum() < lab.size:
        roc_figure(lab, {"model": res["p_model"], "human": hp}, out / "roc.png")
    split_half_figure(hp, [s.c for s in stims], out / "split_half.png")
    print(f"Physion towers, {len(stims)} stimuli, {a.folds}-fold held-out: Pearson {summ['pearson_human']:.3f} "
          f"Spearman {summ['spearman_human']:.3f} accuracy {summ['accuracy_model']:.3f} "
          f"(human {summ['accuracy_human']:.3f}; noise ceiling r {summ['noise_ceiling_pearson']:.3f}; "
          f"targets r >= 0.85, acc >= 0.763)")
    return 0

"""``fallrisk fit``: fit Params leaves to rankings, pairwise choices or judgments (``fitting.calibrate``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fallrisk_jax.commands.fieldspec import one_each, params_read, parse_fields, variants
from fallrisk_jax.commands.output import FIELD_HELP, Parser, out_file
from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import write_json_atomic

DEFAULT_FIT = ("friction_scale", "motion_scale")  # those of them that the chosen fields read


def build_parser() -> Parser:
    ap = Parser(prog="fallrisk fit", description="fit model parameters to rankings/judgments")
    ap.add_argument("data", help="rankings, pairwise choices or judgments CSV (calib/README.md)")
    ap.add_argument("--out", required=True, help="params.json to write (figures/cv.json go beside it)")
    ap.add_argument(
        "--fit",
        default=None,
        help="comma-separated physical names (default: those of "
        f"{', '.join(DEFAULT_FIT)} that the chosen fields read)",
    )
    ap.add_argument("--scenes", default=None, help="folder of scene .json files (default: DATA's folder)")
    ap.add_argument("--field", default="earthquake", help=FIELD_HELP)
    ap.add_argument("--folds", type=int, default=1)
    ap.add_argument("--steps", type=int, default=60, help="most optimiser steps (default 60)")
    ap.add_argument("--tol", type=float, default=1e-6,
                    help="stop once the loss changes by <= TOL x max(1, |loss|) on 3 steps in a row "
                         "(default 1e-6; 0 runs all --steps)")
    ap.add_argument("--method", choices=("lbfgs", "adam"), default="lbfgs")
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument(
        "--temperature", type=float, default=1.0, help="pairwise logistic temperature (logit units)"
    )
    ap.add_argument("--config", default=None)
    return ap


def fit_set(requested: str | None, read: set[str], fields) -> list[str]:
    """The leaves to fit: the requested ones (each must be read by a chosen field) or the default."""
    from fallrisk_jax.fitting.calibrate import fit_mask

    if requested is None:
        names = [n for n in DEFAULT_FIT if n in read]
        if not names:
            raise InputError(
                f"--fit: the fields {', '.join(fields)} read none of {', '.join(DEFAULT_FIT)}; "
                f"name the parameters to fit, e.g. --fit {min(read)}"
            )
        return names
    names = [n.strip() for n in requested.split(",") if n.strip()]
    fit_mask(names)  # unknown names
    for n in names:
        if n not in read:
            raise InputError(
                f"--fit {n}: no chosen field ({', '.join(fields)}) reads it, so the data cannot move "
                f"it; they read {', '.join(sorted(read))}; drop it or add a field that reads it"
            )
    return names


def fit_main(argv=None) -> int:
    import jax

    from fallrisk_jax.engine.params import to_physical
    from fallrisk_jax.fitting.calibrate import (
        _load_scene_dir,
        _read_data,
        batch_scenes,
        encode,
        fit,
        fold_of,
        heldout_metrics,
        predictions,
        with_weights,
        write_params_json,
    )
    from fallrisk_jax.fitting.rankings import scenes_index

    a = build_parser().parse_args(argv)
    out_file(a.out)
    specs_f = parse_fields(a.field)
    one_each(specs_f)
    (v,) = variants(specs_f, a.config, {})
    cfg, fields, p0 = v.cfg, v.fields, v.params
    if a.steps < 1 or a.folds < 1:
        raise InputError("--steps and --folds must be >= 1")
    if not a.tol >= 0:
        raise InputError(f"--tol {a.tol}: must be >= 0 (0 runs all --steps)")
    if a.lr <= 0 or a.temperature <= 0:
        raise InputError("--lr and --temperature must be > 0")
    data_path = Path(a.data)
    specs = _load_scene_dir(Path(a.scenes) if a.scenes else data_path.parent)
    index = scenes_index(specs)
    pairs, juds = _read_data(data_path, index)
    scene_names = [s.name for s in specs]
    data = encode(pairs, juds, scene_names, index)
    scenes = batch_scenes(specs, cfg)
    names = fit_set(
        a.fit, params_read(jax.tree_util.tree_map(lambda x: x[0], scenes), p0, cfg, fields), fields
    )
    out = Path(a.out)
    n_p, n_j = len(pairs), len(juds)
    pair_scene = np.asarray(data.pair_scene)[: max(n_p, 1)]
    jud_scene = np.asarray(data.jud_scene)[: max(n_j, 1)]
    real_p = np.arange(len(pair_scene)) < n_p
    real_j = np.arange(len(jud_scene)) < n_j

    def run(d, desc):
        return fit(
            p0,
            scenes,
            d,
            cfg,
            fields,
            names,
            a.steps,
            a.lr,
            a.temperature,
            progress=True,
            desc=desc,
            method=a.method,
            tol=a.tol,
        )

    cv = {}
    if a.folds > 1:
        used = sorted(set(pair_scene[real_p].tolist()) | set(jud_scene[real_j].tolist()))
        if len(used) < a.folds:
            raise InputError(f"--folds {a.folds}: only {len(used)} scene(s) carry data; use fewer folds")
        out.parent.mkdir(parents=True, exist_ok=True)
        f_used = fold_of([scene_names[i] for i in used], a.folds)
        fold = np.full(len(scene_names), -1)
        fold[used] = f_used
        pj_all = np.zeros(len(jud_scene))
        folds_out = []
        for k in range(a.folds):
            tp, tj = real_p & (fold[pair_scene] != k), real_j & (fold[jud_scene] != k)
            hp, hj = real_p & (fold[pair_scene] == k), real_j & (fold[jud_scene] == k)
            pk, _ = run(with_weights(data, tp, tj), f"fold {k + 1}/{a.folds}")
            pred = predictions(pk, scenes, data, cfg, fields)
            pj_all[hj] = pred["p_judgment"][hj]
            m = heldout_metrics(pred, data, hp, hj)
            m["params"] = {n: to_physical(pk)[n] for n in names}
            folds_out.append(m)
            print(
                f"fold {k + 1}: " + ", ".join(f"{kk}={v:.3f}" for kk, v in m.items() if isinstance(v, float))
            )
        pooled = heldout_metrics(
            {"p_judgment": pj_all, "pair_margin": np.zeros(len(pair_scene))},
            data,
            np.zeros(len(pair_scene), bool),
            real_j,
        )
        accs = [m["pair_accuracy"] for m in folds_out if "pair_accuracy" in m]
        if accs:
            pooled["pair_accuracy_mean"] = float(np.mean(accs))
        cv = {"folds": folds_out, "pooled": pooled}
        print("held-out: " + ", ".join(f"{kk}={v:.3f}" for kk, v in pooled.items() if isinstance(v, float)))
        if n_j >= 3:
            from fallrisk_jax.report.figures import scatter_model_human

            scatter_model_human(
                pj_all[real_j],
                np.asarray(data.jud_k / data.jud_n)[real_j],
                out.parent / "fit_heldout_scatter.png",
                "held-out model p vs share yes",
            )
    pf, losses = run(data, "fit (all data)")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_params_json(out, pf, names, {"fields": list(fields), "final_loss": min(losses)})
    if cv:
        write_json_atomic(out.parent / "cv.json", cv, indent=2)
    print(
        f"wrote {out}: "
        + ", ".join(f"{n}={to_physical(pf)[n]:.4g}" for n in names)
        + f" (loss {losses[0]:.4f} -> {min(losses):.4f})"
    )
    return 0

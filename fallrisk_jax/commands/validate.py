"""``fallrisk validate INPUT --field F --trials N``: MuJoCo Monte Carlo (``validate.sim``) beside the model.

``--field`` takes the same syntax as ``score`` (one field): ``earthquake:pga_g=0.5`` simulates the validator's
``earthquake_0.5g`` and scores the model at the same strength; the validator's names (``earthquake_0.5g``,
``wind_12``) are aliases.  Without a setting the strength is the config's (``earthquake.pga_g``,
``wind.speed_ms``) for both; a ``wind.direction_deg`` in the config fixes the simulated wind's heading
too (+- ``wind.jitter_deg``).

``--calibration`` takes several scenes (or folders of scene JSONs) and bins the model's p_fall against the
simulated frequency (``commands.calibration``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fallrisk_jax.commands.fieldspec import parse_fields, variants
from fallrisk_jax.commands.output import FIELD_HELP, INPUT_HELP, Parser, add_config_args, out_folder
from fallrisk_jax.errors import InputError, read_parsed
from fallrisk_jax.report.atomic import write_json_atomic


def build_parser() -> Parser:
    ap = Parser(
        prog="fallrisk validate", description="Monte-Carlo MuJoCo P(fall) of a scene beside the model's"
    )
    ap.add_argument("scene", nargs="+", help=INPUT_HELP + "; with --calibration: several, or folders of "
                    "scene JSONs")
    ap.add_argument(
        "--field",
        required=True,
        help=FIELD_HELP + " (one field: earthquake, wind or human); "
        "the validator's names earthquake_0.5g, wind_12 also work",
    )
    ap.add_argument("--trials", type=int, default=100, help="Monte-Carlo trials per scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--truth", default=None, help="stored truth JSON to compare with (oracle format); with "
                    "--calibration the folder of the truth files, named like the scene files (then nothing "
                    "is simulated); auto: each scene's ../truth/<scene file name> (the oracle's layout)")
    ap.add_argument("--calibration", action="store_true",
                    help="bin the model's p_fall against the simulated frequency over all the scenes: per "
                    "bin count, mean prediction, observed frequency (Wilson 95 %%); Brier score and its "
                    "decomposition; --out writes calibration_<field>.json and reliability_<field>.png")
    ap.add_argument("--bins", type=int, default=10, help="--calibration: number of bins (default 10)")
    ap.add_argument("--binning", choices=("uniform", "quantile"), default="uniform",
                    help="--calibration: equal-width bins over [0, 1] (default) or equal-count bins")
    ap.add_argument("--no-progress", action="store_true")
    add_config_args(ap)
    return ap


def sim_field(name: str, params, cfg=None) -> tuple[str, dict]:
    """The validator's field name and extra parameters for the engine's field at ``params``' strength (and
    ``cfg``'s wind direction, where it fixes one)."""
    from fallrisk_jax.engine.params import to_physical

    phys = to_physical(params)
    if name == "earthquake":
        return f"earthquake_{phys['pga_g']:.4g}g", {}
    if name == "wind":
        w = cfg.wind if cfg is not None else None
        heading = {} if w is None or w.direction_deg is None else {"direction_deg": w.direction_deg,
                                                                  "jitter_deg": w.jitter_deg}
        return f"wind_{phys['wind_speed_ms']:.4g}", heading
    if name == "human":
        m = phys["motion_scale"]
        return "human", (
            {}
            if abs(m - 1.0) < 1e-6
            else {"hand_speed": (1.0 * m, 2.0 * m), "foot_speed": (1.0 * m, 3.0 * m)}
        )
    raise InputError(f"--field {name}: the validator simulates earthquake, wind or human")


def _truth(path: str, field: str) -> dict:
    p = Path(path)
    t = read_parsed(p, json.loads, "JSON", prefix="--truth ", invalid_fix="give the oracle's truth file")
    if not isinstance(t, dict) or not isinstance(t.get("fields"), dict):
        raise InputError(
            f"--truth {p}: no 'fields' object; give the oracle's truth file (truth/scene_XX.json)"
        )
    truth = t["fields"].get(field)
    if not isinstance(truth, dict):
        has = ", ".join(sorted(t["fields"])) or "none"
        raise InputError(f"--truth {p} has no field {field!r}; it has {has}: validate one of those, or give "
                         f"the truth file of {field!r}")
    return truth


def _model_p(spec, v, shapes=None) -> dict[str, float]:
    """The engine's p_fall per object (``shapes``: common padded sizes: several scenes, one compile)."""
    from fallrisk_jax.cli import _walkable
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    scene = build_scene(spec, v.cfg, shapes)
    if "human" in v.fields:
        _walkable(spec, scene, v.cfg)
    (f,) = v.fields
    out = score_jit(scene, v.params, v.cfg, v.fields)[f]
    return {o.name: float(out.p_fall[i]) for i, o in enumerate(spec.objects)}


def _print_table(spec, field, a, res, model_p, truth) -> dict:
    from fallrisk_jax.fitting import metrics
    from fallrisk_jax.validate.sim import agreement

    hdr = f"{'object':<16} {'p_fall':>7} {'ci95':>15} {'p_topple':>8} {'model':>7}"
    if truth is not None:
        hdr += f" {'stored':>7} {'in CI':>5}"
    print(f"{spec.name}  field={field}  trials={a.trials}  seed={a.seed}")
    print(hdr)
    for name, (p, lo, hi, pt) in res.items():
        line = f"{name:<16} {p:7.3f} [{lo:6.3f},{hi:6.3f}] {pt:8.3f} {model_p.get(name, float('nan')):7.3f}"
        if truth is not None and name in truth:
            tp = truth[name]["p_fall"]
            line += f" {tp:7.3f} {'yes' if lo <= tp <= hi else 'NO':>5}"
        print(line)
    names = [n for n in res if n in model_p]
    sp = np.array([res[n][0] for n in names])
    mp_ = np.array([model_p[n] for n in names])
    summary = {"spearman": metrics.spearman(mp_, sp) if len(names) > 2 else float("nan")}
    lab = sp >= 0.2
    summary["auc"] = metrics.auc(lab, mp_) if 0 < lab.sum() < len(lab) else float("nan")
    print(f"model vs simulation: Spearman {summary['spearman']:.3f}  AUC(p>=0.2) {summary['auc']:.3f}")
    if truth is not None:
        ag = agreement(res, truth)
        summary["agreement"] = {k: v for k, v in ag.items() if k != "rows"}
        print(
            f"stored p_fall inside simulated CI: {ag['truth_in_sim_ci']:.0%} of {ag['n']}; "
            f"CIs overlap: {ag['ci_overlap']:.0%}; largest |difference| {ag['max_abs_diff']:.3f}"
        )
    return summary


def validate_main(argv=None) -> int:
    from fallrisk_jax.commands.output import print_warnings
    from fallrisk_jax.config import parse_set
    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.validate.sim import simulate, write_calib

    a = build_parser().parse_args(argv)
    out_folder(a.out)
    specs_f = parse_fields(a.field, allow_all=False)
    if len(specs_f) != 1:
        raise InputError(
            "--field: the validator simulates one field per run, e.g. --field earthquake:pga_g=0.5"
        )
    if a.trials < 1 or a.workers < 1:
        raise InputError("--trials and --workers must be >= 1")
    (v,) = variants(specs_f, a.config, parse_set(a.set))
    field, extra = sim_field(v.fields[0], v.params, v.cfg)
    if a.calibration:
        from fallrisk_jax.commands.calibration import calibration_main

        return calibration_main(a, v, field, extra)
    if len(a.scene) != 1:
        raise InputError(f"validate compares one scene with the model, got {len(a.scene)}; give one, or "
                         f"--calibration to bin the model against the simulation over several")
    (scene_arg,) = a.scene
    if a.truth == "auto":
        from fallrisk_jax.commands.calibration import truth_file

        a.truth = str(truth_file("auto", Path(scene_arg), 1))
    truth = _truth(a.truth, field) if a.truth else None
    spec, _, _, warns = read_input(Path(scene_arg), v.cfg)  # an input with no objects is refused there
    print_warnings(scene_arg, warns)
    model_p = _model_p(spec, v)
    res = simulate(spec, field, a.trials, a.seed, workers=a.workers, progress=not a.no_progress, **extra)
    summary = _print_table(spec, field, a, res, model_p, truth)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {
            "scene": spec.name,
            "field": field,
            "trials": a.trials,
            "seed": a.seed,
            "objects": {
                n: {"p_fall": r[0], "ci95": [r[1], r[2]], "p_topple": r[3], "model_p_fall": model_p.get(n)}
                for n, r in res.items()
            },
            **summary,
        }
        write_json_atomic(out / f"sim_{field}.json", doc)
        write_calib(res, spec.name, field, a.trials, out)
        print(f"wrote {out}/sim_{field}.json, judgments_{field}.csv, pairs_{field}.csv")
    return 0

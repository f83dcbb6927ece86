"""``fallrisk sensitivity``: gradients of the risk and where to move flagged objects
(``fitting.sensitivity``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fallrisk_jax.commands.fieldspec import nothing_at_risk, one_each, parse_fields, stronger, variants
from fallrisk_jax.commands.output import FIELD_HELP, INPUT_HELP, Parser, add_config_args, out_folder
from fallrisk_jax.report.atomic import write_json_atomic, write_text_atomic


def build_parser() -> Parser:
    ap = Parser(
        prog="fallrisk sensitivity", description="gradients of the risk and where to move flagged objects"
    )
    ap.add_argument("input", help=INPUT_HELP)
    ap.add_argument(
        "--field", default="earthquake", help=FIELD_HELP + " (several fields: independent hazards)"
    )
    ap.add_argument(
        "--out", default=None, help="folder for sensitivity.json, sensitivity.csv and the bar plot"
    )
    add_config_args(ap)
    ap.add_argument("--params", default=None, help="params.json from `fallrisk fit`")
    return ap


def _write(out: Path, names, fields, p, grads, gp, gr, adv, thr) -> None:
    from fallrisk_jax.fitting.sensitivity import _bar_plot

    K = len(names)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        out / "sensitivity.json",
            {
                "fields": list(fields),
                "objects": names,
                "p_fall": p.tolist(),
                "param_gradients": {k: v.tolist() for k, v in grads.items()},
                "d_p_fall_d_xy": gp[:K].tolist(),
                "d_risk_J_d_xy": gr[:K].tolist(),
                "flag_p_fall": thr,
                "advice": adv,
            },
        indent=2,
    )
    rows = ["object,p_fall," + ",".join(grads) + ",dp_dx,dp_dy"]
    for j, n in enumerate(names):
        rows.append(
            f"{n},{p[j]:.6g},"
            + ",".join(f"{grads[k][j]:.6g}" for k in grads)
            + f",{gp[j, 0]:.6g},{gp[j, 1]:.6g}"
        )
    write_text_atomic(out / "sensitivity.csv", "\n".join(rows) + "\n")
    _bar_plot(grads, names, out / "param_gradients.png")
    print(f"wrote {out / 'sensitivity.json'}, {out / 'sensitivity.csv'}, {out / 'param_gradients.png'}")


def sensitivity_main(argv=None) -> int:
    from fallrisk_jax.cli import _walkable
    from fallrisk_jax.commands.output import print_warnings
    from fallrisk_jax.config import parse_set
    from fallrisk_jax.fitting.sensitivity import advise, p_obj_jit, param_gradients, position_gradients
    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.scene.device import build_scene

    a = build_parser().parse_args(argv)
    out_folder(a.out)
    specs_f = parse_fields(a.field)
    one_each(specs_f)
    (v,) = variants(specs_f, a.config, parse_set(a.set), a.params)
    cfg, fields, params = v.cfg, v.fields, v.params
    spec, _, _, warns = read_input(Path(a.input), cfg)  # an input with no objects is refused there
    print_warnings(a.input, warns)
    scene = build_scene(spec, cfg)
    if "human" in fields:
        _walkable(spec, scene, cfg)
    names = [o.name for o in spec.objects]
    K = len(names)
    thr = cfg.risk.flag_p_fall
    p = np.asarray(p_obj_jit(params, scene, cfg, fields))[:K]
    if p.max() < thr:
        found = {
            s.label: stronger(s.name, params, lambda q: np.asarray(p_obj_jit(q, scene, cfg, fields))[:K], thr)
            for s in specs_f
        }
        print(nothing_at_risk([s.label for s in specs_f], names, {"+".join(fields): p}, found, thr))
    grads = {k: g[:K] for k, g in param_gradients(scene, params, cfg, fields).items()}
    gp, gr = position_gradients(scene, params, cfg, fields)
    print(
        f"fields: {', '.join(s.label for s in specs_f)}; "
        "d risk_J / d leaf (J per unit of the unconstrained leaf)"
    )
    print("object".ljust(16) + "p_fall".rjust(8) + "".join(k[:14].rjust(15) for k in grads))
    for j, n in enumerate(names):
        print(n[:16].ljust(16) + f"{p[j]:8.3f}" + "".join(f"{grads[k][j]:15.4g}" for k in grads))
    adv = advise(spec, scene, params, cfg, fields)
    for a_ in adv:
        print(a_["advice"])
    if a.out:
        _write(Path(a.out), names, fields, p, grads, gp, gr, adv, thr)
    return 0

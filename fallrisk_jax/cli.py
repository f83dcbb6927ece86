"""``fallrisk``: the command line. Thin: parse, load, call the pipeline, write reports.

Every user error is one line on stderr and exit code 2; nothing is written unless every input parsed.
"""
from __future__ import annotations

import argparse
import sys
import time
from importlib import resources
from pathlib import Path

from fallrisk_jax.errors import InputError

FIELD_CHOICES = ("earthquake", "wind", "human", "all")
SCENE_EXT = {".json"}


def _fields(arg: str) -> tuple[str, ...]:
    from fallrisk_jax.engine.fields import get_field

    if arg == "all":
        return ("earthquake", "wind", "human")
    try:
        get_field(arg)
    except KeyError as e:
        raise InputError(f"field {arg!r} is not available ({e.args[0]}); use earthquake, wind, human or all") from None
    return (arg,)


def _expand_inputs(items: list[str]) -> list[Path]:
    from fallrisk_jax.perception import io as fio

    out: list[Path] = []
    for it in items:
        p = Path(it)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder; check the path")
        if p.is_dir() and not (p / "depth.png").exists():
            found = sorted(q for q in p.iterdir() if q.is_file() and (
                q.suffix.lower() in SCENE_EXT | fio.CLOUD_EXT | fio.MESH_EXT) and not q.name.startswith("."))
            found += sorted(q for q in p.iterdir() if q.is_dir() and (q / "depth.png").exists())
            if not found:
                raise InputError(f"{p}: folder holds no scene, scan or RGB-D frame; give files or a folder of them")
            out.extend(found)
        else:
            out.append(p)
    return out


def load_any(path: Path, cfg):
    """Any input -> (SceneSpec, cloud or None, segmentation or None)."""
    from fallrisk_jax.perception import io as fio
    from fallrisk_jax.scene.spec import SceneSpec

    obj = fio.load_input(path, material_density=cfg.material.density_kg_m3,
                         material_friction=cfg.material.friction)
    if isinstance(obj, SceneSpec):
        return obj, None, None
    from fallrisk_jax.perception.perceive import perceive

    spec, seg = perceive(obj, cfg)
    for w in list(getattr(obj, "warnings", [])) + list(getattr(seg, "warnings", [])):
        print(f"warning: {path.name}: {w}", file=sys.stderr)
    return spec, obj, seg


def _config(args):
    from fallrisk_jax.config import load_config, parse_set

    return load_config(args.config, parse_set(args.set))


def _params(args, cfg):
    from fallrisk_jax.engine.params import init_params

    params = init_params(cfg)
    if getattr(args, "params", None):
        from fallrisk_jax.fit.calibrate import load_params_json

        params = load_params_json(args.params, cfg)
    return params


def cmd_score(args) -> int:
    import jax
    from tqdm import tqdm

    from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes
    from fallrisk_jax.report.risk_json import build_report, ranked_table, write_json_atomic
    from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes

    cfg = _config(args)
    fields = _fields(args.field)
    params = _params(args, cfg)
    paths = _expand_inputs(args.inputs)
    stems = [p.stem if p.is_file() else p.name for p in paths]
    if len(set(stems)) != len(stems):
        raise InputError("two inputs share a name; their reports would collide in --out; rename one")
    loaded = [load_any(p, cfg) for p in tqdm(paths, desc="loading", disable=len(paths) < 2 or args.quiet,
                                                  file=sys.stderr)]
    specs = [x[0] for x in loaded]
    shapes = None if len(specs) == 1 else common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = [build_scene(s, cfg, shapes) for s in tqdm(specs, desc="voxelising", file=sys.stderr,
                                                          disable=len(specs) < 2 or args.quiet)]
    if "human" in fields:
        from fallrisk_jax.human.field import check_walkable

        for sc, spec in zip(scenes, specs):
            try:
                check_walkable(sc, cfg)
            except InputError as e:
                raise InputError(f"{spec.name}: {e}".replace(f"{spec.name}: the scene: ", f"{spec.name}: ")) from None
    if len(specs) == 1:
        results = [score_jit(scenes[0], params, cfg, fields)]
    else:
        batch = score_batch(stack_scenes(scenes), params, cfg, fields)
        results = [jax.tree_util.tree_map(lambda x, i=i: x[i], batch) for i in range(len(specs))]
    jax.block_until_ready(results)
    out = Path(args.out)
    for i, (spec, cloud, seg) in enumerate(tqdm(loaded, desc="writing", disable=len(loaded) < 2 or args.quiet,
                                                file=sys.stderr)):
        target = out if len(loaded) == 1 else out / stems[i]
        report = build_report(spec, results[i], params, cfg)
        write_json_atomic(target / "risk.json", report)
        if not args.quiet:
            print(ranked_table(report, list(fields)))
        if args.figures:
            _figures(target, spec, report, list(fields), cloud, seg, results[i], cfg, params)
    return 0


def _figures(target: Path, spec, report, fields, cloud, seg, result, cfg, params) -> None:
    from fallrisk_jax.report.viz import plot_top_view

    plot_top_view(target / "risk_top.png", spec, report, fields)
    f0 = fields[0]
    risks = {o["id"]: o["risk_J"][f0] for o in report["objects"]}
    if cloud is None:
        from fallrisk_jax.report.meshes import write_scene_mesh

        write_scene_mesh(target / "risk_scene.glb", spec, risks)
    if cloud is not None and seg is not None:
        from fallrisk_jax.report.scanviz import plot_scan_risk, write_risk_cloud

        write_risk_cloud(target / "risk_cloud.ply", cloud, seg, risks)
        plot_scan_risk(target / "risk_scan.png", cloud, seg, spec, risks)
    if "human" in fields:
        from fallrisk_jax.human.field import write_figures

        write_figures(target, spec, cfg, params)


def demo_scene_path() -> Path:
    return Path(str(resources.files("fallrisk_jax") / "data" / "demo_room.json"))


def cmd_demo(args) -> int:
    args.inputs = [str(demo_scene_path())]
    args.figures = True
    t0 = time.perf_counter()
    rc = cmd_score(args)
    if not args.quiet:
        print(f"wrote {Path(args.out) / 'risk.json'} and {Path(args.out) / 'risk_top.png'} "
              f"({time.perf_counter() - t0:.1f} s)")
    return rc


def _delegate(module: str, func: str, argv: list[str]) -> int:
    import importlib

    try:
        mod = importlib.import_module(f"fallrisk_jax.{module}")
    except ImportError as e:
        raise InputError(f"this command needs fallrisk_jax.{module}, which failed to import ({e}); "
                         f"reinstall with pip install -e '.[dev,sim,mocap]'") from None
    return int(getattr(mod, func)(argv) or 0)


def model_p_fall(scene_path: str, sim_field: str, argv_sets: list[str] | None = None) -> dict[str, float]:
    """The engine's p_fall per object for a validator field name (``earthquake_0.5g``, ``wind_12``, ``human``)."""
    import re

    from fallrisk_jax.config import load_config, parse_set
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    sets = parse_set(argv_sets)
    m = re.fullmatch(r"earthquake(?:_([0-9.]+)g)?", sim_field)
    w = re.fullmatch(r"wind(?:_([0-9.]+))?", sim_field)
    if m:
        field = "earthquake"
        sets.setdefault("earthquake.pga_g", m.group(1) or "0.5")
    elif w:
        field = "wind"
        sets.setdefault("wind.speed_ms", w.group(1) or "12")
    else:
        field = sim_field
    cfg = load_config(None, sets)
    (fld,) = _fields(field)
    spec, _, _ = load_any(Path(scene_path), cfg)
    out = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, (fld,))[fld]
    return {o.name: float(out.p_fall[i]) for i, o in enumerate(spec.objects)}


def cmd_validate(argv: list[str]) -> int:
    """``fallrisk validate SCENE --field F --trials N ...``: MuJoCo Monte Carlo beside the model's p_fall."""
    from fallrisk_jax.validate.sim import validate_main

    pos = [a for a in argv if not a.startswith("-")]
    field = None
    if "--field" in argv and argv.index("--field") + 1 < len(argv):
        field = argv[argv.index("--field") + 1]
    model = None
    if pos and field and "-h" not in argv and "--help" not in argv:
        model = model_p_fall(pos[0], field)
    return int(validate_main(argv, model_p=model) or 0)


SUBCOMMANDS = {
    "mocap": ("human.mocap", "mocap_main", "derive the body-part motion model from a motion-capture file"),
    "validate": (None, cmd_validate, "simulate a scene in MuJoCo and compare with the model"),
    "fit": ("fit.calibrate", "fit_main", "fit Params to human rankings or judgments"),
    "physion": ("physion.fit", "physion_main", "fit and predict the Physion towers human judgments"),
    "sensitivity": ("fit.sensitivity", "sensitivity_main", "gradients of risk and where to move flagged objects"),
}


def _score_args(p: argparse.ArgumentParser, need_inputs: bool) -> None:
    if need_inputs:
        p.add_argument("inputs", nargs="+", help="scene .json, scan (PLY/PCD/XYZ/NPY/mesh), RGB-D folder, or a folder")
    p.add_argument("--out", required=need_inputs, default="demo_out", help="output folder")
    p.add_argument("--field", default="all", choices=FIELD_CHOICES)
    p.add_argument("--config", help="TOML config (see configs/default.toml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key, e.g. wind.speed_ms=15")
    p.add_argument("--params", help="params.json from `fallrisk fit`")
    p.add_argument("--figures", action="store_true", help="also write PNG figures (and a coloured cloud for scans)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bars")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fallrisk", description="Which objects in a room may fall, and why.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    _score_args(sub.add_parser("score", help="score scenes or scans; writes DIR/risk.json"), True)
    _score_args(sub.add_parser("demo", help="score the built-in demo room"), False)
    for name, (_, _, helptext) in SUBCOMMANDS.items():
        sub.add_parser(name, help=helptext, add_help=False)
    return ap




def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in SUBCOMMANDS:
            module, func, _ = SUBCOMMANDS[argv[0]]
            if module is None:
                return func(argv[1:])
            return _delegate(module, func, argv[1:])
        args = build_parser().parse_args(argv)
        if args.cmd == "score":
            return cmd_score(args)
        if args.cmd == "demo":
            return cmd_demo(args)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

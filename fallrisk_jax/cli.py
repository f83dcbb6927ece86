"""``fallrisk``: the command line. Thin: parse, load, call the pipeline, write reports.

Every user error is one line on stderr (``error: ...``) and exit code 2, and nothing is written unless every
input parsed; ``score --keep-going`` scores what it can instead and exits 3 (see ``commands.output``).
The subcommands ``fit``, ``sensitivity`` and ``validate`` live in ``fallrisk_jax.commands``.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from importlib import resources
from pathlib import Path

from fallrisk_jax.commands.fieldspec import parse_fields, variants
from fallrisk_jax.commands.output import (
    BAD_INPUT,
    EXIT_CODES,
    FIELD_HELP,
    INPUT_HELP,
    OK,
    SOME_FAILED,
    Parser,
    add_config_args,
    format_rows,
    format_table,
    out_folder,
    print_warnings,
    ranked_rows,
)
from fallrisk_jax.commands.stream import add_cache_arg, add_stream_args
from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import write_text_atomic


def _expand_inputs(items: list[str], failed: list | None = None) -> list[Path]:
    """Files, folders and list files -> input paths (``batch.discover``); with ``failed`` (--keep-going) a
    bad item is logged there."""
    from fallrisk_jax.batch.discover import expand_inputs

    return expand_inputs(items, failed)


def _config(args):
    from fallrisk_jax.config import load_config, parse_set

    return load_config(args.config, parse_set(args.set))


def _one_line(e: BaseException) -> str:
    from fallrisk_jax.batch.host import one_line

    return one_line(e)


def _attempt(failed: list | None, name: str, fn):
    """``fn()``; with --keep-going (``failed`` a list) a failing input is logged there and None returned."""
    if failed is None:
        return fn()
    try:
        return fn()
    except Exception as e:  # noqa: BLE001 - any failure of one input is that input's failure
        failed.append({"input": name, "error": _one_line(e)})
        return None


def _walkable(spec, scene, cfg):
    from fallrisk_jax.human.field import check_walkable

    try:
        check_walkable(scene, cfg)
    except InputError as e:
        raise InputError(f"{spec.name}: {e}".replace(f"{spec.name}: the scene: ", f"{spec.name}: ")) from None
    return scene


def _prepare(paths: list[Path], vs, failed, quiet: bool) -> list[tuple]:
    """Load, size and voxelise every input: ``[(path, (spec, cloud, seg), scene)]`` of those that worked."""
    from tqdm import tqdm

    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes

    cfg = vs[0].cfg
    bar = {"disable": len(paths) < 2 or quiet, "file": sys.stderr}
    items = []
    for p in tqdm(paths, desc="loading", **bar):
        x = _attempt(failed, str(p), lambda p=p: (read_input(p, cfg), ))
        if x:
            print_warnings(p, x[0].warnings)
        sh = x and _attempt(failed, str(p), lambda x=x: needed_shapes(x[0].spec, cfg))
        if sh:
            items.append((p, tuple(x[0][:3]), sh))  # (spec, cloud, segmentation)
    shapes = None if len(items) == 1 and len(paths) == 1 else (
        common_shapes([sh for _, _, sh in items]) if items else None)
    out = []
    for p, x, _ in tqdm(items, desc="voxelising", **bar):
        sc = _attempt(failed, str(p), lambda x=x: build_scene(x[0], cfg, shapes))
        for v in vs if sc is not None else ():
            if "human" in v.fields:
                sc = _attempt(failed, str(p), lambda x=x, sc=sc, v=v: _walkable(x[0], sc, v.cfg))
                if sc is None:
                    break
        if sc is not None:
            out.append((p, x, sc))
    return out


def _scorer(scenes):
    """``run(variant, params) -> [{field: FieldRisk}]`` per scene (one scene: score_jit, else one batch)."""
    import jax

    from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes

    stacked = stack_scenes(scenes) if len(scenes) > 1 else None

    def run(v, params):
        if stacked is None:
            return [score_jit(scenes[0], params, v.cfg, v.fields)]
        batch = score_batch(stacked, params, v.cfg, v.fields)
        return [jax.tree_util.tree_map(lambda x, i=i: x[i], batch) for i in range(len(scenes))]

    return run


def _nothing_note(vs, run, i: int, spec, result: dict) -> str | None:
    """One line when no object of scene ``i`` is flagged under any field, naming a stronger setting."""
    import numpy as np

    from fallrisk_jax.commands.fieldspec import STRONGER, nothing_at_risk, stronger
    from fallrisk_jax.engine.params import to_physical

    thr = vs[0].cfg.risk.flag_p_fall
    K = len(spec.objects)
    p_now = {lab: np.asarray(r.p_fall)[:K] for lab, r in result.items()}
    if not K or any(float(p.max()) >= thr for p in p_now.values()):
        return None
    best: dict = {}  # per field name its strongest variant
    for v in vs:
        for f, lab in zip(v.fields, v.labels, strict=True):
            s = to_physical(v.params)[STRONGER[f][1]] if f in STRONGER else 0.0
            if f not in best or s > best[f][0]:
                best[f] = (s, v, lab)
    found = {lab: stronger(f, v.params, lambda p, v=v, f=f: np.asarray(run(v, p)[i][f].p_fall)[:K], thr)
             for f, (_, v, lab) in best.items()}
    return nothing_at_risk(list(result), [o.name for o in spec.objects], p_now, found, thr)


def _write_errors(out: Path, failed: list[dict]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "errors.jsonl"
    write_text_atomic(path, "".join(json.dumps(f, sort_keys=True) + "\n" for f in failed))
    return path


def cmd_score(args) -> int:
    import jax
    from tqdm import tqdm

    from fallrisk_jax.config import parse_set
    from fallrisk_jax.report.html import write_html_report
    from fallrisk_jax.report.risk_json import build_report, write_json_atomic

    _config(args)  # --config / --set problems first, named as such
    out_folder(args.out)
    vs = variants(parse_fields(args.field), args.config, parse_set(args.set), args.params)
    failed = [] if getattr(args, "keep_going", False) else None
    paths = _expand_inputs(args.inputs, failed)
    many = len(paths) + len(failed or []) > 1
    from fallrisk_jax.batch.discover import check_unique
    from fallrisk_jax.commands.stream import score_stream, wants_stream

    check_unique(paths)
    if not args.no_cache:
        from fallrisk_jax.batch import cache

        cache.enable()
    if getattr(args, "inputs", None) is not None and wants_stream(args, len(paths)):
        return score_stream(args, vs, paths, failed or [])
    ready = _prepare(paths, vs, failed, args.quiet)
    out = Path(args.out)
    if not ready:
        print(f"error: every input failed; see {_write_errors(out, failed)}", file=sys.stderr)
        return SOME_FAILED
    run = _scorer([sc for _, _, sc in ready])
    results: list[dict] = [{} for _ in ready]
    for v in vs:
        for i, r in enumerate(run(v, v.params)):
            results[i].update({lab: r[f] for f, lab in zip(v.fields, v.labels, strict=True)})
    jax.block_until_ready(results)
    labels = list(results[0])
    rows, notes = [], []
    pages: list = []  # (label, risk.json document, folder of its figures) for report.html
    for i, (p, (spec, cloud, seg), _) in enumerate(tqdm(ready, desc="writing", file=sys.stderr,
                                                          disable=len(ready) < 2 or args.quiet)):
        target = out / (p.stem if p.is_file() else p.name) if many else out
        report = build_report(spec, results[i], vs[0].params, vs[0].cfg, seg)
        write_json_atomic(target / "risk.json", report)
        if args.figures:
            _figures(target, spec, report, labels, cloud, seg, results[i], vs[0].cfg, vs[0].params)
        pages.append((p.stem if p.is_file() else p.name, report, target))
        note = None if args.quiet else _nothing_note(vs, run, i, spec, results[i])
        if note:
            notes.append(f"{spec.name}: {note}" if many else note)
        if args.quiet:
            continue
        if args.format == "table":
            print(format_table(ranked_rows(report, labels), labels, vs[0].cfg.risk.flag_p_fall))
            if note:
                print(notes[-1])
        else:
            rows.extend(ranked_rows(report, labels))
    if pages:
        write_html_report(out, pages)
    if rows:
        print(format_rows(rows, labels, args.format))
        for n in notes:
            print(n, file=sys.stderr)
    if failed:
        path = _write_errors(out, failed)
        for f in failed:
            print(f"failed: {f['input']}: {f['error']}", file=sys.stderr)
        print(f"{len(failed)} of {len(failed) + len(ready)} inputs failed; listed in {path}", file=sys.stderr)
        return SOME_FAILED
    return OK


def _figures(target: Path, spec, report, fields, cloud, seg, result, cfg, params) -> None:
    from fallrisk_jax.report.viz import plot_top_view

    plot_top_view(target / "risk_top.png", spec, report, fields)
    f0 = fields[0]
    risks = {o["id"]: o["risk_J"][f0] for o in report["objects"]}
    if cloud is None:
        from fallrisk_jax.report.meshes import write_scene_mesh

        write_scene_mesh(target / "risk_scene.glb", spec, risks)
    if cloud is not None and seg is not None:
        from fallrisk_jax.report.scanviz import plot_scan_risk, write_label_cloud, write_risk_cloud

        write_risk_cloud(target / "risk_cloud.ply", cloud, seg, risks)
        write_label_cloud(target / "label_cloud.ply", cloud, seg)
        plot_scan_risk(target / "risk_scan.png", cloud, seg, spec, risks)
    if any(f.split(":")[0] == "human" for f in fields):
        from fallrisk_jax.human.field import write_figures

        write_figures(target, spec, cfg, params)


def demo_scene_path() -> Path:
    return Path(str(resources.files("fallrisk_jax") / "data" / "demo_room.json"))


def cmd_demo(args) -> int:
    args.inputs = [str(demo_scene_path())]
    args.figures = True
    args.keep_going = False
    t0 = time.perf_counter()
    rc = cmd_score(args)
    if not args.quiet:
        print(f"wrote {Path(args.out) / 'risk.json'} and {Path(args.out) / 'risk_top.png'} "
              f"({time.perf_counter() - t0:.1f} s)",
              file=sys.stdout if args.format == "table" else sys.stderr)
    return rc


SUBCOMMANDS = {
    "fit": ("commands.fit", "fit_main", "fit Params to human rankings or judgments"),
    "sensitivity": ("commands.sensitivity", "sensitivity_main",
                    "gradients of risk and where to move flagged objects"),
    "validate": ("commands.validate", "validate_main",
                 "simulate a scene in MuJoCo and compare with the model"),
    "mocap": ("human.mocap", "mocap_main", "derive the body-part motion model from a motion-capture file"),
    "physion": ("physion.fit", "physion_main", "fit and predict the Physion towers human judgments"),
}


def _delegate(module: str, func: str, argv: list[str]) -> int:
    import importlib

    try:
        mod = importlib.import_module(f"fallrisk_jax.{module}")
    except ImportError as e:
        raise InputError(f"this command needs fallrisk_jax.{module}, which failed to import ({e}); "
                         f"reinstall with pip install -e '.[dev,sim,mocap,cluster]'") from None
    # their argparse parsers too: a usage error is one `error:` line (``Parser.error``), not usage + message
    plain = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = Parser.error
    try:
        return int(getattr(mod, func)(argv) or 0)
    finally:
        argparse.ArgumentParser.error = plain


def _score_args(p: argparse.ArgumentParser, need_inputs: bool) -> None:
    if need_inputs:
        p.add_argument("inputs", nargs="+", help=INPUT_HELP + ", or a folder of them")
    p.add_argument("--out", required=need_inputs, default="demo_out", help="output folder")
    p.add_argument("--field", default="all", help=FIELD_HELP + "; several settings of one field give one "
                   "column each (earthquake:pga_g=0.3,earthquake:pga_g=0.5)")
    add_config_args(p)
    p.add_argument("--params", help="params.json from `fallrisk fit`")
    p.add_argument("--format", choices=("table", "json", "csv"), default="table",
                   help="the ranked table's form")
    p.add_argument("--figures", action="store_true",
                   help="also write PNG figures (and a coloured cloud for scans)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bars")
    add_cache_arg(p)
    if need_inputs:
        p.add_argument("--keep-going", action="store_true",
                       help="score the inputs that work; log each failed one in OUT/errors.jsonl; exit 3")
        add_stream_args(p)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fallrisk_jax")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="fallrisk", description="Which objects in a room may fall, and why.")
    ap.add_argument("--version", action="version", version=f"fallrisk {_version()}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    _score_args(sub.add_parser("score", help="score scenes or scans; writes OUT/risk.json",
                               epilog=EXIT_CODES), True)
    _score_args(sub.add_parser("demo", help="score the built-in demo room", epilog=EXIT_CODES), False)
    for name, (_, _, helptext) in SUBCOMMANDS.items():
        sub.add_parser(name, help=helptext, add_help=False)
    return ap


def _library_logging() -> None:
    """The library logs its warnings and the CLI prints them (``warning: ...``): keep Python's last-resort
    handler from printing each a second time."""
    lg = logging.getLogger("fallrisk_jax")
    if not any(isinstance(h, logging.NullHandler) for h in lg.handlers):
        lg.addHandler(logging.NullHandler())


def _exit_on_sigterm():
    """SIGTERM unwinds like Ctrl-C (exit 143), so half-written outputs' temporaries are removed.
    Returns the previous handler (``None`` off the main thread, where none is installed)."""
    import signal
    import threading

    def stop(signum, _frame):
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        return signal.signal(signal.SIGTERM, stop)
    return None


def main(argv: list[str] | None = None) -> int:
    import signal

    prev = _exit_on_sigterm()
    try:
        return _main(argv)
    finally:
        if prev is not None:
            signal.signal(signal.SIGTERM, prev)


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _library_logging()
    try:
        if argv and argv[0] in SUBCOMMANDS:
            module, func, _ = SUBCOMMANDS[argv[0]]
            return _delegate(module, func, argv[1:])
        args = build_parser().parse_args(argv)
        return cmd_score(args) if args.cmd == "score" else cmd_demo(args)
    except InputError as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return BAD_INPUT
    except OSError as e:  # unreadable file, a folder where a file was meant, disk full
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"error: {where}{e.strerror or e}; check the path and its permissions", file=sys.stderr)
        return BAD_INPUT
    except SystemExit as e:  # --help / --version, and the delegated commands' argparse
        return e.code if isinstance(e.code, int) else (0 if e.code is None else BAD_INPUT)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

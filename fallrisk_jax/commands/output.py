"""What every command shares: the argument parser (a usage error is one ``error:`` line, exit 2), the exit
codes, and the ranked table in table / JSON / CSV form."""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys

from fallrisk_jax.errors import InputError

OK, BAD_INPUT, SOME_FAILED = 0, 2, 3
EXIT_CODES = (
    "exit codes: 0 ok; 2 bad input (one 'error:' line on stderr, nothing written); "
    "3 some inputs failed (score --keep-going: the rest were scored, OUT/errors.jsonl lists the failed "
    "ones); 130 interrupted"
)
FIELD_HELP = (
    "comma list of field[:key=value[:key=value]]: earthquake, wind, human or all; key=value sets that "
    "field's config section, e.g. earthquake:pga_g=0.5,wind:speed_ms=12"
)
INPUT_HELP = "scene .json, scan (PLY/PCD/XYZ/NPY/mesh) or RGB-D folder"


class Parser(argparse.ArgumentParser):
    """``argparse`` whose usage errors are ``InputError`` (printed as one line by ``cli.main``)."""

    def __init__(self, *a, **kw):
        kw.setdefault("epilog", EXIT_CODES)
        super().__init__(*a, **kw)

    def error(self, message: str):
        raise InputError(f"{self.prog}: {message}; see {self.prog} --help")


def add_config_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--config", help="TOML config (see configs/default.toml)")
    ap.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a config key, e.g. wind.speed_ms=15"
    )


def ranked_rows(report: dict, labels: list[str]) -> list[dict]:
    """The objects of one report, ranked by their largest risk_J over ``labels``."""
    objs = sorted(report["objects"], key=lambda o: -max((o["risk_J"][f] for f in labels), default=0.0))
    return [
        {
            "scene": report["scene"]["name"],
            "rank": r,
            "object": o["id"],
            "support": o["support"],
            "mass_kg": o["mass_kg"],
            "p_fall": {f: o["p_fall"][f] for f in labels},
            "risk_J": {f: o["risk_J"][f] for f in labels},
            "flagged": {f: o["flagged"][f] for f in labels},
        }
        for r, o in enumerate(objs, 1)
    ]


def format_rows(rows: list[dict], labels: list[str], fmt: str) -> str:
    """``json``: one array of rows; ``csv``: one header, a ``p_fall[label]``, ``risk_J[label]`` and
    ``flagged[label]`` column per field."""
    if fmt == "json":
        return json.dumps(rows, indent=1)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        ["scene", "rank", "object", "support", "mass_kg"]
        + [f"{k}[{f}]" for f in labels for k in ("p_fall", "risk_J", "flagged")]
    )
    for r in rows:
        w.writerow(
            [r["scene"], r["rank"], r["object"], r["support"], r["mass_kg"]]
            + [r[k][f] for f in labels for k in ("p_fall", "risk_J", "flagged")]
        )
    return buf.getvalue().rstrip("\n")


def print_warnings(path, warnings) -> None:
    """What an input's reader and perception noticed (``inputs.Input.warnings``), one stderr line each."""
    from pathlib import Path

    for w in warnings:
        print(f"warning: {Path(path).name}: {w}", file=sys.stderr)


def out_folder(path: str | None, option: str = "--out") -> None:
    """Refuse an ``--out`` folder that is an existing file, before any work."""
    from pathlib import Path

    if path is not None and Path(path).exists() and not Path(path).is_dir():
        raise InputError(f"{option} {path}: is a file; give a folder (new or existing)")


def out_file(path: str, option: str = "--out") -> None:
    """Refuse an ``--out`` file that is an existing folder, before any work."""
    from pathlib import Path

    if Path(path).is_dir():
        raise InputError(
            f"{option} {path}: is a folder; give the file to write, e.g. {Path(path) / 'params.json'}"
        )


def format_table(rows: list[dict], labels: list[str], flag_p: float) -> str:
    """The ranked table of one scene's rows, one line per object, a ``p_fall`` and ``risk_J`` column pair per
    field (headed by its full label, so variants of one field stay apart)."""
    name_w = max([len(r["object"]) for r in rows] + [6])
    sup_w = max([len(r["support"]) for r in rows] + [7])
    col_w = [max(len(f) + 2, 12) for f in labels]
    head = f"{'rank':>4}  {'object':<{name_w}}  {'support':<{sup_w}}  {'mass_kg':>7}"
    head += "".join(f"  {f + ' p':>{w}}  {'risk_J':>8}" for f, w in zip(labels, col_w, strict=True))
    scene = rows[0]["scene"] if rows else ""
    lines = [f"scene {scene}: {len(rows)} objects", head]
    for r in rows:
        line = f"{r['rank']:>4}  {r['object']:<{name_w}}  {r['support']:<{sup_w}}  {r['mass_kg']:>7.3f}"
        for f, w in zip(labels, col_w, strict=True):
            flag = "*" if r["flagged"][f] else " "
            line += f"  {r['p_fall'][f]:>{w - 1}.3f}{flag}  {r['risk_J'][f]:>8.3f}"
        lines.append(line)
    lines.append(f"(* flagged: p_fall >= {flag_p:.2f})")
    return "\n".join(lines)

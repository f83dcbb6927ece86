"""``report.html``: one self-contained page for people (inline CSS, figures as base64 PNG, no links out).

Input: the ``risk.json`` documents ``build_report`` writes, one per scored input, each with the folder its
figures were written to.  Per input: a ranked table per field (flagged rows marked), the scan's supports when
the input is a scan, and the figures found in its folder.  Every piece of text is HTML-escaped.
"""
from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable
from pathlib import Path

from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import write_text_atomic

# figures the score command writes, in page order: (file name, caption)
FIGURES = (
    ("risk_top.png", "top view: objects coloured by risk"),
    ("risk_scan.png", "the scan from above and from the side, objects coloured by risk"),
    ("human_primary.png", "human field: where people walk"),
    ("human_limbs.png", "human field: limb sweeps"),
)

CSS = """
body { font-family: DejaVu Sans, Arial, sans-serif; margin: 24px; color: #1b1b1b; background: #ffffff; }
h1 { font-size: 22px; margin: 0 0 6px 0; }
h2 { font-size: 19px; margin: 28px 0 6px 0; border-bottom: 2px solid #28405a; padding-bottom: 3px; }
h3 { font-size: 15px; margin: 16px 0 4px 0; }
p.meta { color: #444; margin: 2px 0; font-size: 13px; }
table { border-collapse: collapse; margin: 6px 0 12px 0; font-size: 13px; }
th { background: #28405a; color: #ffffff; padding: 4px 10px; text-align: left; }
td { padding: 3px 10px; border-bottom: 1px solid #b8c0c8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.row0 td { background: #ffffff; }
tr.row1 td { background: #eef1f5; }
tr.flag td { background: #ffcdc4; font-weight: bold; }
span.flag { color: #a01010; }
p.none { color: #2a6a2a; font-weight: bold; }
p.warn { color: #8a5a00; }
figure { margin: 10px 0 18px 0; }
figure img { max-width: 100%; border: 1px solid #c8c8c8; }
figcaption { font-size: 12px; color: #555; }
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(v, fmt: str) -> str:
    return "" if v is None else format(float(v), fmt)


def _fields(report: dict) -> list[str]:
    fields = report.get("config", {}).get("fields")
    if fields:
        return list(fields)
    objs = report.get("objects", [])
    return list(objs[0]["risk_J"]) if objs else []


def is_scan(report: dict) -> bool:
    """A scored scan carries perception's blocks (the floor it found, the point counts)."""
    scene = report.get("scene", {})
    return "floor" in scene or "points" in scene


def _field_table(report: dict, field: str) -> str:
    objs = sorted(report.get("objects", []), key=lambda o: -float(o["risk_J"].get(field, 0.0)))
    rows = []
    for r, o in enumerate(objs, 1):
        flagged = bool(o.get("flagged", {}).get(field, False))
        cls = "flag" if flagged else f"row{r % 2}"
        mark = '<span class="flag">&#9873; flagged</span>' if flagged else ""
        rows.append(
            f'<tr class="{cls}"><td class="num">{r}</td><td>{_e(o["id"])}</td>'
            f'<td>{_e(o.get("kind") or "")}</td>'
            f'<td>{_e(o.get("support", ""))}</td><td class="num">{_num(o.get("mass_kg"), ".3f")}</td>'
            f'<td class="num">{_num(o["p_fall"].get(field), ".3f")}</td>'
            f'<td class="num">{_num(o["risk_J"].get(field), ".3g")}</td><td>{mark}</td></tr>')
    head = ("<tr><th>rank</th><th>object</th><th>kind</th><th>support</th><th>mass (kg)</th><th>p_fall</th>"
            "<th>risk (J)</th><th>flagged</th></tr>")
    return f'<table class="ranked" data-field="{_e(field)}">{head}{"".join(rows)}</table>'


def _supports_table(report: dict) -> str:
    sups = report.get("scene", {}).get("supports") or []
    if not sups:
        return ""
    count: dict[str, int] = {}
    for o in report.get("objects", []):
        count[o.get("support", "")] = count.get(o.get("support", ""), 0) + 1
    rows = []
    for i, s in enumerate(sups):
        seen = s.get("seen")
        rows.append(
            f'<tr class="row{i % 2}"><td>{_e(s.get("id", ""))}</td>'
            f'<td class="num">{_num(s.get("height_above_floor"), ".3f")}</td>'
            f'<td class="num">{_num(s.get("area_m2"), ".3f")}</td>'
            f'<td>{"" if seen is None else ("yes" if seen else "no (inferred)")}</td>'
            f'<td>{_e(s.get("owner") or "")}</td><td class="num">{count.get(s.get("id", ""), 0)}</td></tr>')
    head = ("<tr><th>support</th><th>height above floor (m)</th><th>area (m&sup2;)</th><th>seen</th>"
            "<th>part of</th><th>objects on it</th></tr>")
    return f'<h3>Supports found in the scan</h3><table class="supports">{head}{"".join(rows)}</table>'


def _figures(folder: Path | None) -> str:
    if folder is None:
        return ""
    out = []
    for name, caption in FIGURES:
        p = Path(folder) / name
        if p.is_file():
            b64 = base64.b64encode(p.read_bytes()).decode("ascii")
            out.append(f'<figure><img alt="{_e(caption)}" src="data:image/png;base64,{b64}">'
                       f"<figcaption>{_e(name)}: {_e(caption)}</figcaption></figure>")
    return "".join(out)


def _flagged(report: dict, field: str) -> list[dict]:
    return [o for o in report.get("objects", []) if o.get("flagged", {}).get(field)]


def _section(i: int, label: str, report: dict, folder: Path | None) -> str:
    scene = report.get("scene", {})
    fields = _fields(report)
    thr = report.get("config", {}).get("risk", {}).get("flag_p_fall")
    parts = [f'<section id="input-{i}"><h2>{_e(label)}</h2>',
             f'<p class="meta">scene {_e(scene.get("name", ""))}'
             f' &middot; source {_e(scene.get("source", ""))}'
             f' &middot; {len(report.get("objects", []))} objects'
             + (f" &middot; flagged when p_fall &ge; {_e(thr)}" if thr is not None else "") + "</p>"]
    for w in scene.get("warnings") or []:
        parts.append(f'<p class="warn">warning: {_e(w)}</p>')
    if not any(_flagged(report, f) for f in fields):
        parts.append('<p class="none">Nothing flagged: no object reaches the p_fall threshold in any '
                     'field.</p>')
    for f in fields:
        fl = _flagged(report, f)
        summary = ", ".join(_e(o["id"]) for o in fl) if fl else "none"
        parts.append(f"<h3>{_e(f)}</h3><p class=\"meta\">flagged: {summary}</p>{_field_table(report, f)}")
    if is_scan(report):
        parts.append(_supports_table(report))
    parts.append(_figures(folder))
    parts.append("</section>")
    return "".join(parts)


def _index(items: list[tuple[str, dict, Path | None]]) -> str:
    rows = []
    for i, (label, rep, _) in enumerate(items):
        fields = _fields(rep)
        nflag = ", ".join(f"{_e(f)} {len(_flagged(rep, f))}" for f in fields)
        objs = rep.get("objects", [])
        top = max(objs, key=lambda o: max(o["risk_J"].values(), default=0.0), default=None)
        tops = "" if top is None else f'{_e(top["id"])} ({max(top["risk_J"].values(), default=0.0):.3g} J)'
        rows.append(f'<tr class="row{i % 2}"><td><a href="#input-{i}">{_e(label)}</a></td>'
                    f'<td class="num">{len(objs)}</td><td>{nflag}</td><td>{tops}</td></tr>')
    head = "<tr><th>input</th><th>objects</th><th>flagged per field</th><th>riskiest (largest risk)</th></tr>"
    return f'<table class="index">{head}{"".join(rows)}</table>'


Entry = tuple[str, dict, Path | str | None]  # (label, risk.json dict, folder holding its PNGs or None)


def render_html(entries: Iterable[Entry], title: str = "fallrisk report") -> str:
    """The page as a string; ``entries``: ``(label, risk.json dict, folder holding its PNGs or None)``."""
    items = [(str(label), rep, None if folder is None else Path(folder)) for label, rep, folder in entries]
    if not items:
        raise InputError("no scored inputs to report; score at least one scene or scan")
    body = [f"<h1>{_e(title)}</h1>", f'<p class="meta">{len(items)} input{"s" if len(items) > 1 else ""}</p>']
    if len(items) > 1:
        body.append(_index(items))
    body += [_section(i, label, rep, folder) for i, (label, rep, folder) in enumerate(items)]
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f"<style>{CSS}</style></head><body>{''.join(body)}</body></html>\n")


def write_html_report(out_dir: str | Path, entries: Iterable[Entry]) -> Path:
    """Write ``out_dir/report.html`` atomically (see ``render_html`` for ``entries``); returns its path."""
    out = Path(out_dir)
    page = render_html(entries)
    return write_text_atomic(out / "report.html", page)


def entries_from_dir(out_dir: str | Path) -> list[tuple[str, dict, Path]]:
    """What ``fallrisk score --out DIR`` wrote: DIR/risk.json, or DIR/<input>/risk.json for a batch."""
    out = Path(out_dir)
    files = [out / "risk.json"] if (out / "risk.json").is_file() else sorted(out.glob("*/risk.json"))
    if not files:
        raise InputError(f"{out}: holds no risk.json; run `fallrisk score ... --out {out}` first")
    entries = []
    for p in files:
        try:
            rep = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"{p}: not a readable risk.json ({e}); score the input again") from None
        entries.append((p.parent.name if p.parent != out else rep.get("scene", {}).get("name", out.name),
                        rep, p.parent))
    return entries

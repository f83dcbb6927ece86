"""Loaders for ranking / pairwise-choice / judgment CSVs (formats in ``calib/README.md``).

Every problem raises ``InputError`` with one line naming the file, the line and the fix.
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from fallrisk_jax.errors import InputError

RANK_COLS = ("participant", "scene", "order")
PAIR_COLS = ("participant", "scene", "a", "b", "winner")
JUDG_COLS = ("scene", "object", "p_yes", "n_raters")


@dataclass(frozen=True)
class Ranking:
    participant: str
    scene: str
    order: tuple[str, ...]  # most likely to fall first


@dataclass(frozen=True)
class Pair:
    participant: str
    scene: str
    winner: str  # judged more likely to fall
    loser: str


@dataclass(frozen=True)
class Judgment:
    scene: str
    object: str | None  # None: the stimulus as a whole
    p_yes: float
    n_raters: int


def scenes_index(specs: Iterable) -> dict[str, list[str]]:
    """``{scene name: [object names]}`` from ``SceneSpec`` objects."""
    return {s.name: [o.name for o in s.objects] for s in specs}


def _read(path: str | Path, cols: tuple[str, ...]) -> tuple[Path, list[tuple[int, dict]]]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file; check the path") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not UTF-8 text; save the CSV as UTF-8") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise InputError(f"{p}: the file is empty; it needs a header ({','.join(cols)}) and at least one row")
    reader = csv.DictReader(lines)
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in cols if c not in header]
    if missing:
        raise InputError(f"{p}: the header lacks {', '.join(missing)}; "
                         f"the first line must be {','.join(cols)}")
    rows = []
    for i, r in enumerate(reader, start=2):
        r = {(k or "").strip(): (v or "").strip() if isinstance(v, str) else v for k, v in r.items()}
        rows.append((i, r))
    if not rows:
        raise InputError(f"{p}: no data rows after the header; add at least one row")
    return p, rows


def _check_scene(p: Path, line: int, scene: str, scenes: dict | None) -> None:
    if not scene:
        raise InputError(f"{p}:{line}: empty scene; give the scene's name")
    if scenes is not None and scene not in scenes:
        known = ", ".join(sorted(scenes)[:5]) + (", ..." if len(scenes) > 5 else "")
        raise InputError(f"{p}:{line}: unknown scene {scene!r}; known scenes: {known}")


def _check_object(p: Path, line: int, scene: str, obj: str, scenes: dict | None) -> None:
    if not obj:
        raise InputError(f"{p}:{line}: empty object name; name an object of scene {scene!r}")
    if scenes is not None and obj not in scenes[scene]:
        raise InputError(f"{p}:{line}: scene {scene!r} has no object {obj!r}; its objects: "
                         f"{', '.join(scenes[scene])}")


def load_rankings(path: str | Path, scenes: dict[str, list[str]] | None = None) -> list[Ranking]:
    """``participant,scene,order`` rows (``order`` = names joined by ``>``, most likely to fall first)."""
    p, rows = _read(path, RANK_COLS)
    out, seen = [], set()
    for line, r in rows:
        part, scene, order = r.get("participant", ""), r.get("scene", ""), r.get("order", "")
        if not part:
            raise InputError(f"{p}:{line}: empty participant; give every row a participant id")
        _check_scene(p, line, scene, scenes)
        if "=" in order:
            raise InputError(f"{p}:{line}: a tie ('=') in the order of {part!r}; rankings must be strict "
                             f"(write pairwise choices for the pairs that are known)")
        names = [n.strip() for n in order.split(">")] if order else []
        if len(names) < 2:
            raise InputError(f"{p}:{line}: participant {part!r} ranks only {len(names)} object(s) "
                             f"in {scene!r}; a ranking needs at least 2 objects")
        for n in names:
            _check_object(p, line, scene, n, scenes)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"{p}:{line}: {', '.join(dup)} appears more than once in the order of {part!r} "
                             f"(a tie); list each object once")
        if (part, scene) in seen:
            raise InputError(f"{p}:{line}: a second ranking by {part!r} of {scene!r}; keep one row per "
                             f"participant and scene")
        seen.add((part, scene))
        out.append(Ranking(part, scene, tuple(names)))
    return out


def load_pairs(path: str | Path, scenes: dict[str, list[str]] | None = None) -> list[Pair]:
    """``participant,scene,a,b,winner`` rows; ``winner`` names ``a`` or ``b``."""
    p, rows = _read(path, PAIR_COLS)
    out = []
    for line, r in rows:
        part, scene, a, b, w = (r.get(c, "") for c in PAIR_COLS)
        if not part:
            raise InputError(f"{p}:{line}: empty participant; give every row a participant id")
        _check_scene(p, line, scene, scenes)
        _check_object(p, line, scene, a, scenes)
        _check_object(p, line, scene, b, scenes)
        if a == b:
            raise InputError(f"{p}:{line}: participant {part!r} compares {a!r} with itself; a pair needs two "
                             f"different objects")
        if w.lower() in ("tie", "equal", "=", "none", ""):
            raise InputError(f"{p}:{line}: no winner ({w!r}) between {a!r} and {b!r}: ties are not allowed; "
                             f"drop the row or name the winner")
        if w not in (a, b):
            raise InputError(f"{p}:{line}: winner {w!r} is neither {a!r} nor {b!r}; name one of the pair")
        out.append(Pair(part, scene, w, b if w == a else a))
    return out


def rankings_to_pairs(rankings: Iterable[Ranking]) -> list[Pair]:
    out = []
    for r in rankings:
        for i in range(len(r.order)):
            for j in range(i + 1, len(r.order)):
                out.append(Pair(r.participant, r.scene, r.order[i], r.order[j]))
    return out


def load_choices(path: str | Path, scenes: dict[str, list[str]] | None = None) -> list[Pair]:
    """Rankings or pairwise choices (told apart by the header), as pairs."""
    p = Path(path)
    try:
        first = next((ln for ln in p.read_text(encoding="utf-8-sig").splitlines() if ln.strip()), "")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file; check the path") from None
    cols = {c.strip() for c in first.split(",")}
    if "order" in cols:
        return rankings_to_pairs(load_rankings(p, scenes))
    if {"a", "b", "winner"} <= cols:
        return load_pairs(p, scenes)
    if not first:
        raise InputError(f"{p}: the file is empty; it needs a header and at least one row")
    raise InputError(f"{p}: header {first!r} is neither {','.join(RANK_COLS)} (rankings), "
                     f"{','.join(PAIR_COLS)} (pairwise choices) nor scene,object,p_yes,n_raters (judgments); "
                     f"fix the header (calib/README.md)")


def load_judgments(path: str | Path, scenes: dict[str, list[str]] | None = None) -> list[Judgment]:
    """``scene,object,p_yes,n_raters`` rows (``object`` empty = the stimulus as a whole)."""
    p, rows = _read(path, JUDG_COLS)
    out, seen = [], set()
    for line, r in rows:
        scene, obj = r.get("scene", ""), r.get("object", "")
        _check_scene(p, line, scene, scenes)
        if obj:
            _check_object(p, line, scene, obj, scenes)
        try:
            py = float(r.get("p_yes", ""))
        except ValueError:
            raise InputError(f"{p}:{line}: p_yes {r.get('p_yes')!r} is not a number; "
                             "give a share in [0, 1]") from None
        if not (math.isfinite(py) and 0.0 <= py <= 1.0):
            raise InputError(f"{p}:{line}: p_yes {py} is outside [0, 1]; give the share of raters saying yes")
        try:
            nr_f = float(r.get("n_raters", ""))
        except ValueError:
            raise InputError(f"{p}:{line}: n_raters {r.get('n_raters')!r} is not a number; "
                             "give the rater count") from None
        if not (math.isfinite(nr_f) and nr_f >= 1 and nr_f == int(nr_f)):
            raise InputError(f"{p}:{line}: n_raters {r.get('n_raters')!r} must be a whole number >= 1")
        key = (scene, obj)
        if key in seen:
            raise InputError(f"{p}:{line}: a second judgment of {scene!r}/{obj or '(stimulus)'}; "
                             "keep one row each")
        seen.add(key)
        out.append(Judgment(scene, obj or None, py, int(nr_f)))
    return out

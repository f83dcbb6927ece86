"""Import the Physion "towers" stimuli (a ``physion_towers`` folder: ``human_by_stim.csv``,
``geometry_objects.csv``) as ``SceneSpec`` stacks.

Each stimulus becomes one primitive scene:

* the yellow zone (a thin kinematic pad, 5 x 5 x 0.01 at the floor) is a piece of furniture of type ``box``
  (no open sides) named ``zone``; the bottom block stands on it;
* the tower blocks and the target cap are objects ``block_0`` (bottom) ... ``block_{n-1}`` and ``target``,
  each resting on the one below (``"support": <name of the block below>``), with its own ``mass`` and
  friction;
* shapes: ``cube`` and ``pyramid`` -> box of extents (scale_x, scale_z, scale_y); ``cylinder``, ``pentagon``,
  ``cone``, ``sphere``, ``torus``, ``pipe``, ``bowl`` -> upright cylinder of height scale_y and radius 0.5
  sqrt(scale_x scale_z) (equal area for a non-uniform scale); the original shape is kept in ``kind``; a cone
  or pyramid has its centre of mass at a quarter of its height (solid, tapering to a point).
* frames: TDW/Unity is left-handed, y up; ours is right-handed, z up: (x, y, z)_tdw -> (x, z, y)_ours, and a
  TDW rotation of ``rot_y_deg`` about y up is a yaw of ``-rot_y_deg`` about our z. TDW positions are the pivot
  at the bottom centre of each object. (All tower blocks have rot_x = rot_z = 0.)

The probe ball's push and the human labels are kept beside the scene (``PhysionStimulus``). Distractors and
occluders (named mesh models) are not modelled; their number is in ``info``.
"""
from __future__ import annotations

import csv
import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.scene.spec import SceneSpec, parse_scene

BOX_SHAPES = {"cube", "pyramid"}
CYL_SHAPES = {"cylinder", "pentagon", "cone", "sphere", "torus", "pipe", "bowl"}
STACK_ROLES = ("tower_block", "target_cap")
QUARTER_COM = {"cone", "pyramid"}  # solid, tapering to a point: COM at h/4


def tdw_to_ours(v) -> np.ndarray:
    """TDW (x, y up, z) -> ours (x, y, z up): swap y and z (also fixes handedness)."""
    x, y, z = (float(a) for a in v)
    return np.array([x, z, y])


@dataclass(frozen=True)
class Push:
    probe_mass: float  # kg
    probe_radius: float  # m (probe sphere, scale/2)
    probe_pos: tuple[float, float, float]  # probe centre, ours (z up)
    force: tuple[float, float, float]  # N-ish (TDW impulse units), ours
    position: tuple[float, float, float]  # where the force acts, ours
    frame: int  # applied once at this frame
    probe_friction: float = float("nan")  # probe's dynamic friction (TDW)
    # dynamic friction of what the probe rolls on (the zone pad), NaN: none
    floor_friction: float = float("nan")
    probe_bounciness: float = 0.0  # TDW bounciness of the probe


@dataclass
class PhysionStimulus:
    name: str
    spec: SceneSpec
    push: Push
    human_p_yes: float
    target_hit_zone_label: bool
    correct: float
    c: int  # raters
    did_tower_fall: bool | None
    blocks: list[dict] = field(default_factory=list)  # raw rows of the stack, bottom up (TDW frame)


def _f(row: dict, key: str, path: Path) -> float:
    try:
        v = float(row[key])
    except (KeyError, ValueError):
        raise InputError(f"{path}: stimulus {row.get('stim_name')!r}: column {key!r} is missing or not a "
                         f"number ({row.get(key)!r})") from None
    if not math.isfinite(v):
        raise InputError(f"{path}: stimulus {row.get('stim_name')!r}: {key} is {v}")
    return v


def _bool(s: str) -> bool | None:
    s = (s or "").strip().lower()
    return True if s == "true" else False if s == "false" else None


def _read_csv(p: Path, need: tuple[str, ...] = ("stim_name",)) -> list[dict]:
    if not p.exists():
        raise InputError(f"{p}: no such file; point to the physion_towers folder (human_by_stim.csv, "
                         f"geometry_objects.csv)")
    with p.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        missing = [c for c in need if c not in (reader.fieldnames or [])]
    if missing:
        raise InputError(f"{p}: no column {', '.join(missing)}; give the physion_towers CSV "
                         f"(its header has {', '.join(need)})")
    if not rows:
        raise InputError(f"{p}: no rows after the header; give the physion_towers CSV with its stimuli")
    return rows


def stack_rows(objs: list[dict]) -> list[dict]:
    """Tower blocks and target cap of one stimulus, bottom up (by base height)."""
    st = [r for r in objs if r["role"] in STACK_ROLES]
    return sorted(st, key=lambda r: (float(r["pos_y"]), r["role"] == "target_cap"))


def stack_gaps(objs: list[dict]) -> np.ndarray:
    """base(k) - top(k-1) (m) for k = 1.. in the raw TDW rows (and the bottom block's base - zone top
    first)."""
    st = stack_rows(objs)
    zone = [r for r in objs if r["role"] == "zone"]
    top0 = float(zone[0]["pos_y"]) + float(zone[0]["scale_y"]) if zone else 0.0
    gaps = [float(st[0]["pos_y"]) - top0]
    for a, b in itertools.pairwise(st):
        gaps.append(float(b["pos_y"]) - (float(a["pos_y"]) + float(a["scale_y"])))
    return np.array(gaps)


def _stimulus(name: str, h: dict, objs: list[dict], path: Path, friction: str) -> PhysionStimulus:
    zone = [r for r in objs if r["role"] == "zone"]
    st = stack_rows(objs)
    if not st:
        raise InputError(f"{path}: stimulus {name!r} has no tower_block/target_cap rows")
    furniture = []
    support = "floor"
    sup_frame = (0.0, 0.0, 0.0)  # world x, y, yaw of the support's frame ("floor": at is world xy)
    if zone:
        z = zone[0]
        zc = tdw_to_ours([z["pos_x"], z["pos_y"], z["pos_z"]])
        zs = (float(z["scale_x"]), float(z["scale_z"]), float(z["scale_y"]))
        furniture.append({"name": "zone", "type": "box", "pos": [float(zc[0]), float(zc[1])],
                          "yaw_deg": -float(z["rot_y_deg"]), "size": list(zs), "open_sides": [],
                          "kind": "physion_zone"})
        support = "zone"
        sup_frame = (float(zc[0]), float(zc[1]), math.radians(-float(z["rot_y_deg"])))
    objects = []
    nblock = 0
    for r in st:
        shape = r["shape"]
        sx, sy, sz = (_f(r, k, path) for k in ("scale_x", "scale_y", "scale_z"))
        if shape in BOX_SHAPES:
            geo = {"shape": "box", "size": [sx, sz, sy]}
        elif shape in CYL_SHAPES:
            geo = {"shape": "cylinder", "radius": 0.5 * math.sqrt(sx * sz), "height": sy}
        else:
            raise InputError(f"{path}: stimulus {name!r}: unknown stack shape {shape!r}")
        if r["role"] == "target_cap":
            oname = "target"
        else:
            oname = f"block_{nblock}"
            nblock += 1
        p = tdw_to_ours([r["pos_x"], r["pos_y"], r["pos_z"]])
        yaw = math.radians(-_f(r, "rot_y_deg", path))
        # "at": offset from the support's centre in the support's frame; yaw relative to an object support
        cx, cy, syaw = sup_frame
        dx, dy = p[0] - cx, p[1] - cy
        c, s = math.cos(syaw), math.sin(syaw)
        at = [c * dx + s * dy, -s * dx + c * dy] if support != "floor" else [float(p[0]), float(p[1])]
        rel_yaw = yaw - syaw if support not in ("floor", "zone") else yaw
        fr = {"static": _f(r, "static_friction", path), "dynamic": _f(r, "dynamic_friction", path)}
        fr["mean"] = 0.5 * (fr["static"] + fr["dynamic"])
        objects.append({"name": oname, **geo, "support": support, "at": at, "yaw_deg": math.degrees(rel_yaw),
                        "mass": _f(r, "mass", path), "friction": fr[friction], "kind": shape})
        support = oname
        sup_frame = (float(p[0]), float(p[1]), yaw)
    scene = {"name": name, "furniture": furniture, "objects": objects}
    spec = parse_scene(scene, source=str(path))
    # a solid cone or pyramid keeps its centre of mass a quarter of its height above its base
    spec.objects = [dataclasses.replace(o, com=(o.com[0], o.com[1], o.center[2] - 0.25 * o.size[2]))
                    if o.kind in QUARTER_COM else o for o in spec.objects]
    probe = [r for r in objs if r["role"] == "probe"]
    if not probe:
        raise InputError(f"{path}: stimulus {name!r} has no probe row")
    pr = probe[0]
    pc = tdw_to_ours([pr["pos_x"], pr["pos_y"], pr["pos_z"]])
    prad = 0.5 * _f(pr, "scale_y", path)
    pc = pc + np.array([0.0, 0.0, prad])  # pivot at the bottom -> centre
    push = Push(probe_mass=_f(pr, "mass", path), probe_radius=prad, probe_pos=tuple(float(v) for v in pc),
                force=tuple(float(v) for v in tdw_to_ours([_f(h, f"push_force_{a}", path) for a in "xyz"])),
                position=tuple(float(v) for v in tdw_to_ours([_f(h, f"push_fpos_{a}", path) for a in "xyz"])),
                frame=int(_f(h, "push_frame", path)), probe_friction=_f(pr, "dynamic_friction", path),
                probe_bounciness=_f(pr, "bounciness", path),
                floor_friction=_f(zone[0], "dynamic_friction", path) if zone else float("nan"))
    spec.info.update({"physion": True, "distractors_or_occluders":
                      sum(r["role"] == "distractor_or_occluder" for r in objs), "friction_used": friction})
    lab = _bool(h.get("target_hit_zone_label", ""))
    if lab is None:
        raise InputError(f"{path}: stimulus {name!r}: target_hit_zone_label "
                         f"{h.get('target_hit_zone_label')!r} is not True/False")
    return PhysionStimulus(name, spec, push, _f(h, "human_p_yes", path), lab, _f(h, "correct", path),
                           int(_f(h, "c", path)), _bool(h.get("did_tower_fall", "")), st)


def load_physion(folder: str | Path | None, friction: str = "static") -> list[PhysionStimulus]:
    """All stimuli of ``folder``'s ``human_by_stim.csv`` with their stacks from its ``geometry_objects.csv``.

    ``friction``: which TDW coefficient becomes the object's (single, MuJoCo-style) friction: ``static``
    (default: it decides whether a block starts to slide), ``dynamic`` or ``mean``.
    """
    if friction not in ("static", "dynamic", "mean"):
        raise InputError(f"friction must be static, dynamic or mean, got {friction!r}")
    if folder is None:
        raise InputError("no Physion folder given; pass the physion_towers folder (human_by_stim.csv, "
                         "geometry_objects.csv), e.g. fallrisk physion DATA/human/physion_towers --out OUT")
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder; pass the physion_towers folder (human_by_stim.csv, "
                         f"geometry_objects.csv)")
    hp, gp = d / "human_by_stim.csv", d / "geometry_objects.csv"
    human = _read_csv(hp)
    geo = _read_csv(gp)
    by: dict[str, list[dict]] = {}
    for r in geo:
        if r.get("role") == "placeholder_destroyed" or _bool(r.get("destroyed_at_frame0", "")):
            continue
        by.setdefault(r["stim_name"], []).append(r)
    out = []
    for h in human:
        name = h["stim_name"]
        if name not in by:
            raise InputError(f"{gp}: no geometry for stimulus {name!r} of {hp.name}")
        out.append(_stimulus(name, h, by[name], gp, friction))
    return out

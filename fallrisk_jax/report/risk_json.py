"""Host-side reports: ``risk.json`` (the CLI contract), the ranked table, atomic writes."""
from __future__ import annotations

import math

import numpy as np

from fallrisk_jax.config import Config
from fallrisk_jax.engine.params import Params, to_physical
from fallrisk_jax.engine.risk import FieldRisk
from fallrisk_jax.geom2d import polygon_area
from fallrisk_jax.report.atomic import (  # noqa: F401  (re-export: the JSON writer)
    SIG_DIGITS,
    round_floats,
    write_json_atomic,
)
from fallrisk_jax.scene.spec import SceneSpec


def _scene_block(spec: SceneSpec) -> dict:
    block = {"name": spec.name, "source": spec.source, "n_objects": len(spec.objects),
             "furniture": [{"name": f.name, "type": f.type, "kind": f.kind, "height": round(f.height, 4)}
                           for f in spec.furniture]}
    if spec.room_size is not None:
        block["room_size"] = list(spec.room_size)
    block.update(spec.info)  # perception: "up", "floor", "supports"
    if "supports" not in block:
        block["supports"] = [
            {"id": s.id, "height_above_floor": round(s.z, 4), "area_m2": None if s.unbounded else
             round(polygon_area(s.polygon), 4), "outline": None if s.unbounded else
             np.round(spec.to_input(np.c_[s.polygon, np.full(len(s.polygon), s.z)]), 4).tolist()}
            for s in spec.surfaces if not s.on_object]
    return block


def build_report(spec: SceneSpec, results: dict[str, FieldRisk], params: Params, cfg: Config,
                 seg=None) -> dict:
    """The ``risk.json`` document for one scene (``results`` leaves ``[K_padded]``). For a scan, ``seg`` (its
    ``perception.segment.Segmentation``) adds each object's ``n_points`` (input points labelled with it) and
    ``seen_fraction`` (share of its completed surface the scan saw)."""
    objs = []
    tops = {s.id: s.owner for s in spec.surfaces if s.on_object}  # an object's top face -> that object
    n = len(spec.objects)
    host = {f: {k: np.asarray(getattr(r, k))[:n] for k in FieldRisk._fields} for f, r in results.items()}
    mass = next(iter(host.values()))["mass_kg"].tolist() if host else None  # the same in every field
    # each field's numbers as lists of what risk.json holds (6 decimals, then ``round_floats``' 6
    # significant digits), one pass a field rather than one a value: the objects need no ``round_floats``
    col = {k: {f: [_sig(round(v, 6)) for v in h[k].tolist()] for f, h in host.items()}
           for k in ("p_fall", "risk_J", "p_topple", "p_fall_own")}
    flag = {f: (h["p_fall"] >= cfg.risk.flag_p_fall).tolist() for f, h in host.items()}
    for i, o in enumerate(spec.objects):
        entry = {
            "id": o.name,
            "kind": o.kind,
            "shape": o.shape,
            "centroid": [_sig(v) for v in np.round(spec.to_input(np.asarray(o.com))[0], 4).tolist()],
            "extent": [_sig(round(float(s), 4)) for s in o.size],
            "support": o.support,
            "carried_by": tops.get(o.support),  # the object it rests on (its fall carries this one), or None
            "mass_kg": None if mass is None else _sig(round(mass[i], 4)),
            "p_fall": {f: c[i] for f, c in col["p_fall"].items()},
            "risk_J": {f: c[i] for f, c in col["risk_J"].items()},
            "p_topple": {f: c[i] for f, c in col["p_topple"].items()},
            "p_fall_own": {f: c[i] for f, c in col["p_fall_own"].items()},
            "flagged": {f: c[i] for f, c in flag.items()},
        }
        if seg is not None and len(seg.n_points) == len(spec.objects):
            entry["n_points"] = int(seg.n_points[i])
            entry["seen_fraction"] = _sig(round(float(seg.seen_fraction[i]), 4))
        objs.append(entry)
    phys = to_physical(params)
    doc = round_floats({  # the numbers risk.json holds, for every reader (tables, --format json/csv, HTML)
        "scene": _scene_block(spec),
        "params": phys,
        "config": {"fields": list(results), "voxel_size_m": cfg.grid.voxel_size_m,
                   "earthquake": {"pga_g": phys["pga_g"], "strong_s": phys["strong_motion_s"],
                                  "pulse_freq_ratio": phys["pulse_freq_ratio"],
                                  "roll_after_share": phys["roll_after_share"]},
                   "wind": {"speed_ms": phys["wind_speed_ms"],
                            "direction_deg": cfg.wind.direction_deg},
                   "risk": {"indicator": cfg.risk.indicator, "flag_p_fall": cfg.risk.flag_p_fall}},
    })
    doc["objects"] = objs  # rounded already
    return doc


def _sig(x: float) -> float:
    """``round_floats`` of one float (``SIG_DIGITS`` significant digits, non-finite kept)."""
    return float(f"{x:.{SIG_DIGITS}g}") if math.isfinite(x) else x

"""Small scene builders for the tests (primitive scene JSON dicts)."""
from __future__ import annotations

import copy
import json

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params
from fallrisk_jax.engine.pipeline import score_jit
from fallrisk_jax.scene.device import Shapes, build_scene
from fallrisk_jax.scene.spec import parse_scene

TABLE = {"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [1.2, 0.8], "height": 0.75}


def write_scenes(folder, scenes: dict) -> None:
    """``{name: scene dict}`` -> ``folder/<name>.json`` (the input folder of a CLI run)."""
    for k, d in scenes.items():
        (folder / f"{k}.json").write_text(json.dumps(d))


def scene_dict(objects, furniture=None, **extra):
    d = {"name": "t", "furniture": copy.deepcopy(furniture if furniture is not None else [TABLE]),
         "objects": copy.deepcopy(objects)}
    d.update(extra)
    return d


def cup(name="cup", at=(0.0, 0.0), support="table", r=0.04, h=0.10, **kw):
    return {"name": name, "shape": "cylinder", "radius": r, "height": h, "support": support, "at": list(at),
            **kw}


def ball(name="ball", at=(0.0, 0.0), support="table", r=0.1, **kw):
    return {"name": name, "shape": "sphere", "radius": r, "support": support, "at": list(at), **kw}


def box(name, size, at=(0.0, 0.0), support="table", **kw):
    return {"name": name, "shape": "box", "size": list(size), "support": support, "at": list(at), **kw}


# one padded shape for every small test scene: one compile per (config, fields) serves them all
SHAPES = Shapes(K=4, Ns=8, P=8, Q=24, grid=(112, 112, 56))
PARAM_KEYS = {"earthquake.pga_g": "pga_g", "wind.speed_ms": "wind_speed_ms"}


def run(d, fields=("earthquake", "wind"), sets=None, cfg=None, shapes=SHAPES):
    """Score a scene dict; returns ({name: {field: (p_fall, risk_J)}}, spec, scene, cfg, params).

    ``sets`` may hold config keys; quake strength and wind speed go to Params (no recompile)."""
    sets = dict(sets or {})
    phys = {PARAM_KEYS[k]: float(sets.pop(k)) for k in list(sets) if k in PARAM_KEYS}
    cfg = cfg or load_config(None, sets)
    spec = parse_scene(d)
    scene = build_scene(spec, cfg, shapes if len(spec.objects) <= shapes.K else None)
    params = from_physical(phys, base=init_params(cfg))
    out = score_jit(scene, params, cfg, tuple(fields))
    res = {o.name: {f: (float(out[f].p_fall[i]), float(out[f].risk_J[i])) for f in fields}
           for i, o in enumerate(spec.objects)}
    return res, spec, scene, cfg, params


def perceived_nearest(scan_dir, scene: str, name: str):
    """Perceive a rendered room's scan (``scan_dir/scene.ply``) and find the reported object nearest to
    ``name``'s settled pose (``scene_views.json``): ``(spec, segmentation, k, distance m, [3] com, [3] true)``
    in the input frame, the benchmark's matching (tests/test_perception_boards.py, _covered.py)."""
    import numpy as np

    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input

    spec, seg = perceive(load_input(scan_dir / f"{scene}.ply"))
    views = json.loads((scan_dir / f"{scene}_views.json").read_text())
    true = np.asarray(views["settled_poses"][name]["pos"], float)
    to_input = np.asarray(spec.to_input_frame)
    com = np.array([np.r_[o.com, 1.0] @ to_input.T for o in spec.objects])[:, :3]
    k = int(np.argmin(np.linalg.norm(com - true, axis=1)))
    return spec, seg, k, float(np.linalg.norm(com[k] - true)), com[k], true

"""From a scan (``PointCloud``) to a ``SceneSpec``: gravity, floor, supports, objects, completed volumes.

Host only (numpy/scipy/Open3D). Stages of :func:`perceive`:

1. clean + units: drop NaN/inf, rescale millimetres (``io.to_metres``), voxel-downsample (``cfg.voxel``),
   keeping the voxel index of every input point so that labels go back to the full cloud;
2. gravity: normals (Open3D), the densest normal direction (within 50 deg of the frame's prior "up" when the
   frame is known: camera clouds y down, ``z up`` PLY); refined by a least-squares fit to the floor;
3. horizontal surfaces: peaks of the height histogram of upward-facing points, split into xy-connected regions
   (2 cm grid); the floor is the lowest large region (a warning when no floor is visible), supports are the
   other large regions;
4. objects: Euclidean clustering (radius graph + connected components) of what is neither floor nor support;
   a cluster resting on a support is an object (a stack when it rests on another object's top), clusters
   reaching below the support are furniture, from which the parts standing on a support are cut out again;
4b. resting (``resting``): a segment whose points leave an empty height gap over its support is split there;
   its upper part rests on a board the scan does not show (inferred with the outline of the board below);
4c. stability (``stability``): a segment that cannot stand on its own (centre of mass outside its contact
   footprint, by the engine's own geometry) is merged into the neighbour it leans on; a segment that is not a
   plausible single volume and whose parts each stand is split at its neck;
5. completion: each object's xy footprint (convex hull of its points, extruded away from a single sensor) is
   filled in columns from the surface it rests on up to the observed top; volume and centre of mass are sums
   over those columns. A cluster whose points fit a sphere resting on its support (``_ball``) is that sphere;
6. stacks: an object resting on another's top is re-based there;
7. coverage: per object, its input points (``Segmentation.n_points``) and the share of its completed surface
   the scan saw (``Segmentation.seen_fraction``, ``coverage.py``).

Modules: ``clean`` (1), ``gravity`` (2), ``supports`` (3), ``segment`` with ``heightmap`` and ``furniture``
(4; the SceneSpec's support surfaces and furniture too), ``complete`` (5), ``stacks`` (6), ``coverage`` (7);
``geometry`` holds the shared helpers, ``config`` the settings (``PerceptionConfig``: the config's
``[perception]``).

The engine frame: metres, z up, floor at z = 0; ``SceneSpec.to_input_frame`` maps it back to the input frame.
"""
from __future__ import annotations

import time

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.clean import Cleaned, clean
from fallrisk_jax.perception.complete import complete_objects
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.coverage import seen_fraction
from fallrisk_jax.perception.covered import covered_supports
from fallrisk_jax.perception.furniture import scene_parts
from fallrisk_jax.perception.geometry import _stem, _to_input_list
from fallrisk_jax.perception.gravity import Frame, gravity_and_floor, normals
from fallrisk_jax.perception.io import PointCloud
from fallrisk_jax.perception.resting import split_unsupported
from fallrisk_jax.perception.segment import (
    FLOOR_LABEL,
    FURNITURE_LABEL,
    INVALID_LABEL,
    Segmentation,
    _segment,
)
from fallrisk_jax.perception.stability import regroup
from fallrisk_jax.perception.stacks import _stacks
from fallrisk_jax.perception.supports import select_supports
from fallrisk_jax.scene.spec import SceneSpec


def perceive(cloud: PointCloud, cfg=None) -> tuple[SceneSpec, Segmentation]:
    """Scan -> (``SceneSpec`` in the engine frame, per-point ``Segmentation`` of the input cloud).

    ``cfg``: the run ``Config`` (its ``perception`` section, and its ``material`` for the objects' density and
    friction and the floor's friction), a ``PerceptionConfig`` (with the default material), or None.
    """
    pc, _, _ = _settings(cfg)
    return perceive_from_frame(*frame_stages(cloud, pc), cfg)


def frame_stages(cloud: PointCloud, cfg: PerceptionConfig) -> tuple[Cleaned, Frame, dict]:
    """Stages 1-2 (clean + units, normals, gravity and floor): (cleaned cloud, frame, timings). What they
    give depends only on the cloud and the settings they read, so a caller may keep it and run the later
    stages (``perceive_from_frame``) under other settings of those stages (``scripts/tune_perception.py``)."""
    timings: dict = {}
    t0 = time.perf_counter()
    cl = clean(cloud, cfg)
    timings["load_downsample_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    nr = normals(cl, cfg)
    timings["normals_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    fr = gravity_and_floor(cl, nr, cfg)
    timings["gravity_floor_s"] = time.perf_counter() - t1
    return cl, fr, timings


def perceive_from_frame(cl: Cleaned, fr: Frame, timings: dict, cfg=None) -> tuple[SceneSpec, Segmentation]:
    """Stages 3-7 of ``perceive`` from the output of ``frame_stages`` (``cl`` and its warnings are not
    changed: a copy of the warnings list is used)."""
    cfg, density, friction = _settings(cfg)
    cl = cl._replace(warnings=list(cl.warnings))
    timings = dict(timings)
    t0 = time.perf_counter() - sum(timings.values())
    t1 = time.perf_counter()
    p = fr.p
    supports = select_supports(fr.regions, fr.floor_region, cfg, p)
    covered = covered_supports(p, fr.patches, fr.regions, supports, fr.floor_region, fr.eyes, cfg)
    supports = sorted(supports + covered, key=lambda r: (r.z, -r.area))
    lab_v = np.full(len(p), FURNITURE_LABEL, np.int64)
    objects_pts, support_pt, is_floor, panels = _segment(p, supports, fr.floor_region, cfg, fr.eyes, cl.col_v)
    lab_v[is_floor] = FLOOR_LABEL
    objects_pts, supports, hidden = split_unsupported(p, objects_pts, supports, cfg)
    objects_pts = regroup(p, objects_pts, supports, fr.eyes, cfg)
    panels = list(panels) + [[] for _ in hidden]
    timings["segment_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    to_input = _to_input_frame(cl, fr)
    parts = scene_parts(p, supports, panels, to_input, cfg, friction)
    for k in hidden:  # boards inferred under segments that do not touch their support (resting.py)
        parts.info_supports[k]["seen"] = False
        cl.warnings.append(f"{cl.src}: {parts.sup_ids[k]} at {supports[k].z:.2f} m above the floor is a "
                           f"board the scan does not show (seen edge-on), inferred under what rests on it")
    for k, r in enumerate(supports):  # a support its objects hide (covered.py)
        if r.covered:
            cl.warnings.append(f"{cl.src}: {parts.sup_ids[k]} at {r.z:.2f} m above the floor is mostly "
                               f"hidden by what rests on it; its extent is inferred from the furniture "
                               f"under it")
    for k, r in enumerate(supports):  # a board seen from below: its top is inferred (supports.view_side)
        if getattr(r, "seen_from", "above") == "below":
            cl.warnings.append(f"{cl.src}: {parts.sup_ids[k]} at {r.z:.2f} m above the floor is seen from "
                               f"below only (its underside); its top, inferred from what rests on it, is "
                               f"not seen")
    lab_v[support_pt] = FURNITURE_LABEL
    objects = complete_objects(p, supports, objects_pts, parts, panels, fr.eyes, to_input, lab_v, cl.warnings,
                               cl.src, cfg, density, friction)
    objects, surfaces = _stacks(objects, parts.surfaces, p, objects_pts, lab_v, cfg)
    if not objects and not supports and np.mean(lab_v == FLOOR_LABEL) > 0.95:
        raise InputError(f"{cl.src}: the scan is a single flat plane with nothing on it; scan the furniture "
                         f"and the objects to assess, not only the floor")
    timings["complete_s"] = time.perf_counter() - t1

    info = _report_info(cl, fr, to_input, parts.info_supports)
    spec = SceneSpec(name=_stem(cl.src), surfaces=surfaces, furniture=parts.furniture, objects=objects,
                     room_size=None, floor_friction=friction, to_input_frame=to_input, info=info,
                     source=cl.src)
    labels = np.full(cl.n_in, INVALID_LABEL, np.int32)
    labels[cl.valid] = lab_v[cl.inv]
    eng = np.full((cl.n_in, 3), np.nan, np.float32)
    eng[cl.valid] = (cl.pts @ fr.R.T - fr.t_vec).astype(np.float32)
    n_points = np.bincount(labels[labels >= 0], minlength=len(objects))[:len(objects)]
    seen = [seen_fraction(o.shape, o.size, o.center, o.yaw, p[idx], cfg.seen_radius, cfg.seen_step)
            for o, (idx, _) in zip(objects, objects_pts, strict=True)]
    timings["total_s"] = time.perf_counter() - t0
    seg = Segmentation(labels, [o.name for o in objects], eng, timings, cl.warnings,
                       [int(n) for n in n_points], [round(s, 4) for s in seen])
    return spec, seg


def _settings(cfg) -> tuple[PerceptionConfig, float, float]:
    """(perception settings, density kg/m^3, friction) from a ``Config``, a ``PerceptionConfig`` or None."""
    from fallrisk_jax.config import Config  # not at import time: fallrisk_jax.config imports this package

    if cfg is None:
        cfg = Config()
    if isinstance(cfg, PerceptionConfig):
        cfg = Config(perception=cfg)
    if not isinstance(cfg, Config):
        raise TypeError(f"perceive: cfg must be a Config, PerceptionConfig or None, not {type(cfg).__name__}")
    return cfg.perception, cfg.material.density_kg_m3, cfg.material.friction


def _to_input_frame(cl: Cleaned, fr: Frame) -> np.ndarray:
    """[4, 4] engine -> input: p_e = R (s p_in) - t, so p_in = R^T (p_e + t) / s."""
    to_input = np.eye(4)
    to_input[:3, :3] = fr.R.T / cl.scale
    to_input[:3, 3] = fr.R.T @ fr.t_vec / cl.scale
    return to_input


def _report_info(cl: Cleaned, fr: Frame, to_input: np.ndarray, info_supports: list) -> dict:
    """``SceneSpec.info``: up, the floor plane, the supports, units, warnings, point counts (input frame)."""
    warnings = cl.warnings
    up_in = fr.R.T @ np.array([0.0, 0.0, 1.0])
    fpt = _to_input_list(np.array([[0.0, 0.0, 0.0]]), to_input)[0]
    d = -float(np.dot(up_in, fpt))
    return {
        "up": [round(float(x), 6) for x in up_in],
        "floor": {"visible": fr.floor_visible, "point": fpt, "normal": [round(float(x), 6) for x in up_in],
                  "plane": [round(float(x), 6) for x in (*up_in, d)],
                  "area_m2": round(float(fr.floor_region.area), 3),
                  "warning": fr.floor_warning},
        "supports": info_supports,
        "units": cl.cloud.units, "scale_to_metres": cl.scale, "warnings": warnings,
        "points": {"input": int(cl.n_in), "valid": int(cl.valid.sum()), "downsampled": len(fr.p)},
    }

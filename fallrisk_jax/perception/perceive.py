"""From a scan (``PointCloud``) to a ``SceneSpec``: gravity, floor, support surfaces, objects, completed volumes.

Host only (numpy/scipy/Open3D). Stages of :func:`perceive`:

1. clean + units: drop NaN/inf, rescale millimetres (``io.to_metres``), voxel-downsample early (``cfg.voxel``),
   keeping the voxel index of every input point so that labels go back to the full cloud;
2. gravity: normals (Open3D), the densest normal direction (within 50 deg of the frame's prior "up" when the
   frame is known: camera clouds y down, ``z up`` PLY); refined by a least-squares fit to the floor;
3. horizontal surfaces: peaks of the height histogram of upward-facing points, split into xy-connected regions
   (2 cm grid); the floor is the lowest large region (a warning when no floor is visible), supports are the
   other large regions;
4. objects: Euclidean clustering (radius graph + connected components) of what is neither floor nor support;
   a cluster resting on a support is an object (a stack when it rests on another object's top), clusters
   reaching below the support are furniture, from which the parts standing on a support are cut out again;
5. completion: each object's xy footprint (convex hull of its points, extruded away from a single sensor) is
   filled in columns from the surface it rests on up to the observed top; volume and centre of mass are sums
   over those columns. A cluster whose points fit a sphere resting on its support (``_ball``) is that sphere.

The engine frame: metres, z up, floor at z = 0; ``SceneSpec.to_input_frame`` maps it back to the input frame.
"""
from __future__ import annotations

import logging
import math
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.clean import _voxel_colours, voxel_downsample
from fallrisk_jax.perception.complete import _ball, _complete, _reach_under, _view_direction
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import _edge_blocked
from fallrisk_jax.perception.geometry import (
    _find,
    _inside_convex,
    _min_area_rect,
    _outline,
    _poly_area,
    _replace_owner,
    _simplify_convex,
    _stem,
    _to_input_list,
)
from fallrisk_jax.perception.gravity import _estimate_up, _normals, _rotation_to_z
from fallrisk_jax.perception.io import PointCloud, to_metres
from fallrisk_jax.perception.segment import (
    FLOOR_LABEL,
    FURNITURE_LABEL,
    INVALID_LABEL,
    UNSEEN_SUPPORT,
    Segmentation,
    _segment,
)
from fallrisk_jax.perception.stacks import _stacks
from fallrisk_jax.perception.supports import _horizontal_regions
from fallrisk_jax.scene.spec import (
    FLOOR,
    FLOOR_HALF_EXTENT,
    Furniture,
    ObjectSpec,
    SceneSpec,
    Solid,
    Surface,
    rect_polygon,
)

log = logging.getLogger(__name__)


def perceive(cloud: PointCloud, cfg: PerceptionConfig | None = None) -> tuple[SceneSpec, Segmentation]:
    """Scan -> (``SceneSpec`` in the engine frame, per-point ``Segmentation`` of the input cloud)."""
    import time

    cfg = cfg or PerceptionConfig()
    timings: dict = {}
    t0 = time.perf_counter()
    src = cloud.source or "the cloud"
    pts_in = np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)
    n_in = len(pts_in)
    if n_in == 0:
        raise InputError(f"{src}: the cloud is empty (0 points); give a scan with points")
    valid = np.isfinite(pts_in).all(axis=1)
    if not valid.any():
        raise InputError(f"{src}: all {n_in} points are NaN/inf; give a scan with valid points")
    warnings = list(cloud.warnings)
    c2 = PointCloud(pts_in[valid], None, src, cloud.kind, cloud.units, 1.0, cloud.frame_hint, cloud.viewpoints)
    c2 = to_metres(c2)
    warnings += [w for w in c2.warnings if w not in warnings]
    scale = c2.scale
    pts = pts_in[valid] * scale
    vox, inv = voxel_downsample(pts, cfg.voxel)
    col_v = _voxel_colours(None if cloud.colors is None else np.asarray(cloud.colors, float).reshape(-1, 3)[valid],
                           inv, len(vox))
    if len(vox) < 100:
        raise InputError(f"{src}: only {len(vox)} distinct {cfg.voxel * 100:.0f} cm cells occupied; give a denser "
                         f"scan of a room")
    timings["load_downsample_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    coarse, _ = voxel_downsample(vox, cfg.normal_voxel)
    nrm_c = _normals(coarse, cfg)
    nrm = nrm_c[cKDTree(coarse).query(vox, workers=-1)[1]]
    # depth noise model: sigma = k * range^2 from the nearest known sensor position
    if c2.viewpoints is not None and len(c2.viewpoints):
        vp = np.asarray(c2.viewpoints, float) * scale
        rng_ = np.min(np.linalg.norm(vox[:, None, :] - vp[None, :, :], axis=2), axis=1)
        sigma = cfg.noise_k * rng_ ** 2
    else:
        sigma = np.zeros(len(vox))
    tol = np.clip(1.5 * sigma, cfg.plane_tol, 0.03)
    timings["normals_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    up = _estimate_up(coarse, nrm_c, c2, cfg)
    cos_h = math.cos(math.radians(cfg.horizontal_deg))
    floor_region = None
    floor_visible = True
    for _pass in range(2):
        R = _rotation_to_z(up)
        p = vox @ R.T
        up_mask = np.abs(nrm @ up) > cos_h
        regions = _horizontal_regions(p, up_mask, tol, cfg)
        big = [r for r in regions if r.area >= cfg.min_floor_area]
        if not big and regions:  # nothing floor-sized: fall back on the largest horizontal surface
            big = [max(regions, key=lambda r: r.area)]
        if not big:
            raise InputError(f"{src}: no horizontal surface found (no floor, table or shelf facing up); scan a "
                             f"scene that shows the floor or a support surface")
        floor_region = min(big, key=lambda r: r.z)
        fp = p[floor_region.idx]
        # refine up with a least-squares plane through the floor region (engine frame), then back
        c = fp.mean(axis=0)
        _, _, vt = np.linalg.svd(fp - c, full_matrices=False)
        nz = vt[2] if vt[2][2] > 0 else -vt[2]
        up_new = R.T @ nz
        up_new /= np.linalg.norm(up_new)
        if _pass == 0:
            if float(up_new @ up) > math.cos(math.radians(0.3)):
                break  # the floor fit agrees with the normals: the regions of this pass stand
            up = up_new
    z_floor = floor_region.z
    zt = np.clip(3.0 * sigma, 0.01, 0.06)
    in_floor = np.zeros(len(p), bool)
    in_floor[floor_region.idx] = True
    for _it in range(3):  # re-centre the floor height on all points near it (noise is symmetric)
        m = (np.abs(p[:, 2] - z_floor) < zt) & (up_mask | in_floor)
        z_floor = float(np.median(p[m, 2]))
    below = float(np.mean(p[:, 2] < z_floor - 0.05))
    if floor_region.area < cfg.floor_visible_area or below > 0.03:
        floor_visible = False
        warnings.append(f"{src}: no floor visible; using the lowest large horizontal surface "
                        f"({floor_region.area:.2f} m^2) as the floor, heights are relative to it")
        log.warning(warnings[-1])
    # engine frame: rotate up to z, floor at 0
    t_vec = np.array([0.0, 0.0, z_floor])
    p = p - t_vec
    for r in regions:
        r.z -= z_floor
    timings["gravity_floor_s"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    supports = [r for r in regions if r is not floor_region and r.extent >= cfg.min_support_extent
                and r.area >= cfg.min_support_area and r.z > cfg.min_support_height]
    supports.sort(key=lambda r: (r.z, -r.area))
    nv = len(p)
    lab_v = np.full(nv, FURNITURE_LABEL, np.int64)
    eyes = None
    if c2.viewpoints is not None and len(c2.viewpoints):
        eyes = (np.asarray(c2.viewpoints, float) * scale) @ R.T - t_vec
    objects_pts, support_pt, is_floor, panels = _segment(p, supports, floor_region, cfg, eyes, col_v)
    lab_v[is_floor] = FLOOR_LABEL
    timings["segment_s"] = time.perf_counter() - t1

    # ---------------------------------------------------------------- completion and the SceneSpec
    t1 = time.perf_counter()
    # engine <- input: p_e = R (s p_in) - t ;  input <- engine: p_in = R^T (p_e + t) / s
    to_input = np.eye(4)
    to_input[:3, :3] = R.T / scale
    to_input[:3, 3] = R.T @ t_vec / scale
    tree_all = cKDTree(p) if eyes is not None and len(eyes) > 1 else None

    surfaces: list[Surface] = [Surface(FLOOR, FLOOR, 0.0, rect_polygon(0, 0, 2 * FLOOR_HALF_EXTENT,
                                                                       2 * FLOOR_HALF_EXTENT, 0.0),
                                       np.zeros(4, bool), (0.0, 0.0, 0.0), cfg.friction, unbounded=True)]
    sup_ids = []
    info_supports = []
    for k, r in enumerate(supports):
        sid = f"support_{k}"
        sup_ids.append(sid)
        poly = _simplify_convex(r.hull, cfg.max_support_vertices)
        cx, cy, _, _, yaw = _min_area_rect(p[r.idx, :2])
        surfaces.append(Surface(sid, "", float(r.z), poly, _edge_blocked(poly, panels[k]), (cx, cy, yaw), None))
        outl = _outline(p[r.idx, :2], cfg.grid)
        o3 = np.concatenate([outl, np.full((len(outl), 1), r.z)], axis=1)
        info_supports.append({"id": sid, "height_above_floor": round(float(r.z), 4),
                              "area_m2": round(float(r.area), 4),
                              "outline": _to_input_list(o3, to_input), "owner": None, "seen": True})

    # furniture: supports that overlap in xy (shelf boards) belong to one piece
    parent = list(range(len(supports)))
    find = partial(_find, parent)

    for i in range(len(supports)):
        for j in range(i + 1, len(supports)):
            a, b = supports[i], supports[j]
            if _inside_convex(a.hull, b.hull, margin=-0.05).any() or _inside_convex(b.hull, a.hull, -0.05).any() \
                    or _inside_convex(a.hull, p[b.idx[:: max(1, len(b.idx) // 200)], :2], 0.0).any():
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(len(supports)):
        groups.setdefault(find(i), []).append(i)
    furniture: list[Furniture] = []
    for gi, (_, members) in enumerate(sorted(groups.items(), key=lambda kv: min(kv[1]))):
        name = f"furniture_{gi}"
        solids = []
        allxy = []
        for si in members:
            r = supports[si]
            cx, cy, sx, sy, yaw = _min_area_rect(p[r.idx, :2])
            solids.append(Solid(name, "box", (cx, cy, r.z / 2), (sx, sy, r.z), yaw))
            allxy.append(p[r.idx, :2])
            surfaces[1 + si] = _replace_owner(surfaces[1 + si], name)
            info_supports[si]["owner"] = name
        cx, cy, sx, sy, yaw = _min_area_rect(np.concatenate(allxy))
        furniture.append(Furniture(name, "scan", tuple(solids), tuple(sup_ids[si] for si in members),
                                   rect_polygon(cx, cy, sx, sy, yaw), ("-y", "+x", "+y", "-x"),
                                   float(max(supports[si].z for si in members))))

    objects: list[ObjectSpec] = []
    lab_v[support_pt] = FURNITURE_LABEL
    for k, (idx, si) in enumerate(objects_pts):
        q = p[idx]
        if si == UNSEEN_SUPPORT:  # a hidden top at the object's lowest seen points, under its footprint
            sid = f"unseen_{k}"
            z_base = float(np.percentile(q[:, 2], 2))
            cx, cy, sx, sy, yaw = _min_area_rect(q[:, :2])
            poly = rect_polygon(cx, cy, sx + 0.06, sy + 0.06, yaw)
            surfaces.append(Surface(sid, sid, z_base, poly, np.zeros(4, bool), (cx, cy, yaw), None))
            furniture.append(Furniture(sid, "scan", (Solid(sid, "box", (cx, cy, z_base / 2),
                                                           (sx + 0.06, sy + 0.06, z_base), yaw),),
                                       (sid,), poly, ("-y", "+x", "+y", "-x"), z_base))
            info_supports.append({"id": sid, "height_above_floor": round(z_base, 4),
                                  "area_m2": round(_poly_area(poly), 4),
                                  "outline": _to_input_list(np.c_[poly, np.full(4, z_base)], to_input),
                                  "owner": sid, "seen": False})
            warnings.append(f"{src}: object_{k} rests on a surface the scan does not show; assumed at its lowest "
                            f"seen point, {z_base:.2f} m above the floor")
            log.warning(warnings[-1])
        else:
            z_base = 0.0 if si < 0 else supports[si].z
            sid = FLOOR if si < 0 else sup_ids[si]
        noise = cfg.noise_k * float(np.min(np.sum((eyes - q.mean(axis=0)) ** 2, axis=1))) if eyes is not None \
            and len(eyes) else 0.0
        view = _view_direction(q, eyes, tree_all, cfg.noise_k)
        vol, com, foot, top = _complete(q, z_base, view, cfg.column, noise=noise)
        cx, cy, sx, sy, yaw = _min_area_rect(foot)
        hz = top - z_base
        name = f"object_{k}"
        obj = ObjectSpec(name, "box", (sx, sy, hz), (cx, cy, z_base + hz / 2), tuple(map(float, com)), yaw, sid,
                         vol, cfg.density, None, cfg.friction, cfg.cd, "scan")
        # an object at rest has its centre of mass over its support: where the seen outline misses it (the
        # object hides the board's corner or back), the support reaches under it
        reach_under = partial(_reach_under, surfaces, si, panels[si] if si >= 0 else [], foot, cfg=cfg)
        reach_under(com, 0.5 * min(sx, sy))
        ball = _ball(q, z_base, view, noise, np.asarray(surfaces[1 + si].polygon) if si >= 0 else None, cfg)
        if ball is not None:  # the whole sphere, seen side and hidden side: its volume and centre of mass
            bx, by, br = ball
            c = (bx, by, z_base + br)
            obj = ObjectSpec(name, "sphere", (2 * br, 2 * br, 2 * br), c, c, 0.0, sid, 4.0 / 3.0 * math.pi * br ** 3,
                             cfg.density, None, cfg.friction, cfg.ball_cd, "scan")
            reach_under(np.array(c), br)
            log.info("%s: %s is a ball, r %.3f m, centre (%.3f, %.3f, %.3f)", src, name, br, *c)
        objects.append(obj)
        lab_v[idx] = k
    objects, surfaces = _stacks(objects, surfaces, p, objects_pts, lab_v, cfg)
    if not objects and not supports and np.mean(lab_v == FLOOR_LABEL) > 0.95:
        raise InputError(f"{src}: the scan is a single flat plane with nothing on it; scan the furniture and the "
                         f"objects to assess, not only the floor")
    timings["complete_s"] = time.perf_counter() - t1

    # ---------------------------------------------------------------- report fields (input frame)
    up_in = R.T @ np.array([0.0, 0.0, 1.0])
    fpt = _to_input_list(np.array([[0.0, 0.0, 0.0]]), to_input)[0]
    d = -float(np.dot(up_in, fpt))
    info = {
        "up": [round(float(x), 6) for x in up_in],
        "floor": {"visible": floor_visible, "point": fpt, "normal": [round(float(x), 6) for x in up_in],
                  "plane": [round(float(x), 6) for x in (*up_in, d)], "area_m2": round(float(floor_region.area), 3),
                  "warning": None if floor_visible else warnings[-1]},
        "supports": info_supports,
        "units": c2.units, "scale_to_metres": scale, "warnings": warnings,
        "points": {"input": int(n_in), "valid": int(valid.sum()), "downsampled": int(nv)},
    }
    spec = SceneSpec(name=_stem(src), surfaces=surfaces, furniture=furniture, objects=objects, room_size=None,
                     floor_friction=cfg.friction, to_input_frame=to_input, info=info, source=src)

    labels = np.full(n_in, INVALID_LABEL, np.int32)
    labels[valid] = lab_v[inv]
    eng = np.full((n_in, 3), np.nan, np.float32)
    eng[valid] = (pts @ R.T - t_vec).astype(np.float32)
    timings["total_s"] = time.perf_counter() - t0
    seg = Segmentation(labels, [o.name for o in objects], eng, timings, warnings)
    return spec, seg

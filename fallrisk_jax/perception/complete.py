"""Stage 5, completion: each object's footprint filled in columns from its support to its observed top (the
ball fit: a sphere), the view direction, the support grown under an object's centre of mass; ObjectSpecs."""
from __future__ import annotations

import logging
import math
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import inside_convex, polygon_area, rect_polygon
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.furniture import SceneParts, _edge_blocked
from fallrisk_jax.perception.geometry import (
    _hull,
    _min_area_rect,
    _principal_extents,
    _replace,
    _simplify_convex,
    _to_input_list,
    depth_noise,
    sight_blocked,
)
from fallrisk_jax.perception.segment import UNSEEN_SUPPORT
from fallrisk_jax.perception.shapes import cylinder
from fallrisk_jax.scene.spec import FLOOR, Furniture, ObjectSpec, Solid, Surface

log = logging.getLogger(__name__)


def hidden_extrusion(xy: np.ndarray, view_dir: np.ndarray | None, noise: float,
                     pts: np.ndarray) -> np.ndarray:
    """``pts`` [M, 2] with copies shifted along ``view_dir`` as far as the object seen as ``xy`` [N, 2] hides
    behind its seen points (``_complete``: until it is as deep as it is wide), or ``pts`` itself."""
    if view_dir is None:
        return pts
    d = np.asarray(view_dir[:2], float)
    top_seen = bool(view_dir[2])
    perp = np.array([-d[1], d[0]])
    lo_d, hi_d = np.percentile(xy @ d, [2, 98])
    lo_w, hi_w = np.percentile(xy @ perp, [2, 98])
    # the 2nd-98th percentile spread of a surface smeared along the rays by noise sigma is ~4 sigma wider
    depth, width = max(hi_d - lo_d - 4.0 * noise, 0.0), hi_w - lo_w
    # seen from above, the top face shows the depth; seen only from the side, the points lie on the near
    # half (at least half a width is hidden behind them; depth noise along the rays inflates the seen depth)
    ext = width - depth if top_seen else max(width - depth, 0.5 * width)
    if ext > 0.1 * width:
        steps = np.linspace(0.0, ext, 6)
        return np.concatenate([pts + s * d for s in steps])
    return pts


def trim_footprint(xy: np.ndarray, pct: float) -> np.ndarray:
    """[N] bool: the points ``xy`` [N, 2] within the ``pct``-th to ``100 - pct``-th percentiles of their
    projections on both axes of their smallest rectangle. The hull of points scattered along the rays by
    the depth noise reaches about sqrt(2 ln N) sigmas past the surface (3.7 sigmas for 1,000 points); the
    percentiles of a face's points reach under 2 sigmas past it (0 keeps all). Off by default
    (``PerceptionConfig.foot_trim_pct``): measured in the README, it ranks the rendered rooms better but
    cuts the sparsely seen half of a partly hidden object."""
    if pct <= 0 or len(xy) < 20:
        return np.ones(len(xy), bool)
    _, _, _, _, yaw = _min_area_rect(xy)
    c, s = math.cos(yaw), math.sin(yaw)
    loc = xy @ np.array([[c, -s], [s, c]])
    lo, hi = np.percentile(loc, [pct, 100.0 - pct], axis=0)
    return np.all((loc >= lo) & (loc <= hi), axis=1)


def _complete(p_obj: np.ndarray, z_base: float, view_dir: np.ndarray | None, col: float,
              top_radius: float = 0.02, noise: float = 0.0, trim: float = 0.0):
    """Fill an object's footprint in columns from ``z_base`` to its observed top.

    ``view_dir``: the horizontal direction the sensor(s) that saw the object looked along (unit xy), or None;
    the far side is hidden: the seen footprint is extruded along it until it is as deep as it is wide
    (round/boxy objects). A column's top is the highest point within ``top_radius`` of it (a wall seen from
    the side leaves a few points per column at random heights, whose maximum underestimates the top).

    ``trim`` (percent): the footprint's hull is taken over the points ``trim_footprint`` keeps (the depth
    noise's tails trimmed).

    Returns (volume m^3, com [3], footprint xy points [M, 2], top z).
    """
    from scipy import ndimage

    xy = p_obj[:, :2]
    core = xy[trim_footprint(xy, trim)]
    foot = hidden_extrusion(core, view_dir, noise, core)
    try:
        hull = _hull(foot)
    except InputError:
        hull = None
    lo = foot.min(axis=0) - col
    hi = foot.max(axis=0) + col
    gx = np.arange(lo[0], hi[0] + col, col)
    gy = np.arange(lo[1], hi[1] + col, col)
    cx, cy = np.meshgrid(gx + col / 2, gy + col / 2, indexing="ij")
    cells = np.stack([cx.ravel(), cy.ravel()], axis=1)
    inside = inside_convex(hull, cells, margin=0.0) if hull is not None else np.zeros(len(cells), bool)
    # observed tops per column, then the highest within top_radius
    q = np.floor((xy - lo) / col).astype(np.int64)
    key = np.clip(q[:, 0], 0, len(gx) - 1) * len(gy) + np.clip(q[:, 1], 0, len(gy) - 1)
    tops = np.full(len(cells), -np.inf)
    np.maximum.at(tops, key, p_obj[:, 2])
    seen = np.isfinite(tops)
    rr = round(top_radius / col)
    if rr > 0:
        yy, xx = np.mgrid[-rr:rr + 1, -rr:rr + 1]
        disk = xx ** 2 + yy ** 2 <= rr ** 2
        img = np.where(seen, tops, -1e9).reshape(len(gx), len(gy))
        dil = ndimage.maximum_filter(img, footprint=disk, mode="constant", cval=-1e9).ravel()
        tops = np.where(seen, dil, tops)
    inside |= seen
    if not inside.any():
        inside = seen
    if (inside & ~seen).any():
        t = cKDTree(cells[seen])
        _, j = t.query(cells[inside & ~seen])
        tops[inside & ~seen] = tops[seen][j]
    cc = cells[inside]
    hgt = np.maximum(tops[inside] - z_base, col)
    vol_c = hgt * col * col
    vol = float(vol_c.sum())
    com = np.array([(cc[:, 0] * vol_c).sum() / vol, (cc[:, 1] * vol_c).sum() / vol,
                    z_base + float((0.5 * hgt * vol_c).sum() / vol)])
    return vol, com, cc, float(z_base + hgt.max())


def _ball(q: np.ndarray, z_base: float, view_dir: np.ndarray | None, noise: float, support: np.ndarray | None,
          cfg: PerceptionConfig) -> tuple[float, float, float] | None:
    """(cx, cy, r) of the sphere resting on the surface at ``z_base`` that the object's points ``q`` lie on,
    or None when they do not show a ball.

    The sphere touches the support (centre z = z_base + r): the algebraic fit, linear in (cx, cy, r,
    k = cx^2 + cy^2), |p - (cx, cy, z_base)|^2 = 2 x cx + 2 y cy + 2 (z - z_base) r - k, is refined by
    Gauss-Newton on the distances to the sphere (the algebraic fit weighs the far points more: on the TUM
    globe it gives r = 0.197 m at RMS 2.25 cm, the distance fit r = 0.204 m at 1.21 cm). It is a ball when the
    RMS residual is small for r and for the depth noise ``noise`` (sigma, m), the seen top is about 2r above
    the support, the extent across the view ``view_dir`` (the larger horizontal extent without one) is about
    2r (only the near half is seen along it), the points are spread over the sphere (not a flat patch) and the
    centre is over ``support`` (polygon, with ``cfg.support_margin``; None: anywhere): the outline as it
    reaches under the object (``_reach_under``), since a ball hides the board behind it (the TUM globe's
    centre is 0.15 m past the seen end of the cabinet top it stands on)."""
    if len(q) < cfg.min_object_points:
        return None
    x, y, z = q[:, 0], q[:, 1], q[:, 2] - z_base
    a = np.stack([2.0 * x, 2.0 * y, 2.0 * z, -np.ones(len(q))], axis=1)
    sol = np.linalg.lstsq(a, x * x + y * y + z * z, rcond=None)[0]
    cx, cy, r = (float(v) for v in sol[:3])
    for _ in range(10):
        if not 2.0 * cfg.voxel < r < cfg.max_object_extent:
            return None
        v = q - np.array([cx, cy, z_base + r])
        d = np.linalg.norm(v, axis=1)
        u = v / np.maximum(d, 1e-9)[:, None]
        step = np.linalg.lstsq(np.stack([u[:, 0], u[:, 1], u[:, 2] + 1.0], axis=1), d - r, rcond=None)[0]
        cx, cy, r = cx + float(step[0]), cy + float(step[1]), r + float(step[2])
        if np.abs(step).max() < 1e-5:
            break
    if not 2.0 * cfg.voxel < r < cfg.max_object_extent:
        return None
    v = q - np.array([cx, cy, z_base + r])
    d = np.linalg.norm(v, axis=1)
    rms = float(np.sqrt(np.mean((d - r) ** 2)))
    if rms > cfg.ball_rms * r or rms > cfg.ball_rms_noise * noise + cfg.ball_rms_floor:
        return None
    lo, hi = cfg.ball_height_min, cfg.ball_height_max
    if not lo <= (float(q[:, 2].max()) - z_base) / (2.0 * r) <= hi:
        return None
    if view_dir is not None:
        across = float(np.ptp(q[:, :2] @ np.array([-view_dir[1], view_dir[0]])))
    else:
        across = float(_principal_extents(q).max())
    lo, hi = cfg.ball_width_min, cfg.ball_width_max
    if not lo <= across / (2.0 * r) <= hi:
        return None
    if float(np.linalg.norm((v / np.maximum(d, 1e-9)[:, None]).mean(axis=0))) > cfg.ball_coverage:
        return None
    if support is not None and not inside_convex(support, np.array([[cx, cy]]), -cfg.support_margin)[0]:
        return None
    return cx, cy, r


def _reach_under(surfaces: list, si: int, panels: list, foot: np.ndarray, com: np.ndarray, rad: float,
                 cfg: PerceptionConfig) -> None:
    """Support ``si`` (``surfaces[1 + si]``; none below 0) grown, in place, under the centre of mass ``com``
    of an object resting on it where its outline misses it, with the object's footprint ``foot`` within
    ``rad``."""
    if si < 0:
        return
    poly = np.asarray(surfaces[1 + si].polygon)
    if inside_convex(poly, com[None, :2], margin=0.0)[0]:
        return
    under = foot[np.linalg.norm(foot - com[:2], axis=1) <= rad]
    grown = _simplify_convex(_hull(np.concatenate([poly, under, com[None, :2]])), cfg.max_support_vertices)
    surfaces[1 + si] = _replace(surfaces[1 + si], polygon=grown, blocked=_edge_blocked(grown, panels, cfg))


def _view_direction(q: np.ndarray, eyes: np.ndarray | None, tree: cKDTree | None,
                    cfg: PerceptionConfig) -> np.ndarray | None:
    """(dx, dy, top seen) or None: the unit horizontal direction along which the sensors that saw the points
    ``q`` looked at them, and 1.0 when one of them was above the object's top (it saw the top face).

    An eye saw the object when the segment from it to the object's centroid passes no other scan point
    (stopping short of the object); views from opposite sides cancel (then nothing is hidden behind)."""
    if eyes is None or len(eyes) == 0:
        return None
    noise_k = cfg.noise_k
    c = q.mean(axis=0)
    r = 0.5 * float(np.ptp(q[:, :2], axis=0).max()) + cfg.view_clearance
    dirs, top_z = [], []
    for e in eyes:
        v = c - e
        L = float(np.linalg.norm(v))
        h = np.linalg.norm(v[:2])
        if L < 1e-6 or h < 1e-6:
            continue
        stop = r + 3.0 * noise_k * L ** 2  # the object's own points scatter along the ray by the depth noise
        if len(eyes) > 1 and tree is not None and stop + cfg.view_min_gap < L and sight_blocked(
                e, c[None], tree, stop, cfg.view_start, cfg.view_step, cfg.view_block_radius)[0]:
            continue
        dirs.append(v[:2] / h)
        top_z.append(e[2])
    if not dirs:
        return None
    s = np.sum(dirs, axis=0)
    n = float(np.linalg.norm(s))
    if n < 0.5 * len(dirs):
        return None
    top_seen = any(ez > q[:, 2].max() + cfg.top_seen_margin for ez in top_z)
    return np.array([s[0] / n, s[1] / n, float(top_seen)])


def _stack_base(p: np.ndarray, objects_pts: list, k: int, z_support: float, cfg: PerceptionConfig) -> float:
    """Where object ``k``'s columns start: its support's height ``z_support``, or the top (95th percentile of
    its heights) of another object on the same support whose top it rests on (``stability._on_top_of``: a
    box on a box; ``stacks`` then re-bases it there)."""
    from fallrisk_jax.perception.stability import _on_top_of  # stability imports this module

    idx, si = objects_pts[k]
    qa = p[idx]
    for j, (jdx, sj) in enumerate(objects_pts):
        if j != k and sj == si and _on_top_of(qa, p[jdx], cfg):
            return max(z_support, float(np.percentile(p[jdx, 2], 95)))
    return z_support


def complete_objects(p: np.ndarray, supports: list, objects_pts: list, parts: SceneParts, panels: list,
                     eyes: np.ndarray | None, to_input: np.ndarray, lab_v: np.ndarray, warnings: list,
                     src: str, cfg: PerceptionConfig, density: float, friction: float) -> list:
    """One ``ObjectSpec`` per segmented object (``objects_pts``: (point indices, support index)), completed in
    columns from its support up (or as a ball), of the material ``density`` (kg/m^3) and ``friction``; labels
    its points ``k`` in ``lab_v``. An object held by a top the
    scan does not show gets a hidden top and furniture of its own (and a warning). Supports grow under the
    objects' centres of mass (``parts`` edited in place)."""
    surfaces, furniture = parts.surfaces, parts.furniture
    info_supports, sup_ids = parts.info_supports, parts.sup_ids
    tree_all = cKDTree(p) if eyes is not None and len(eyes) > 1 else None
    objects: list[ObjectSpec] = []
    for k, (idx, si) in enumerate(objects_pts):
        q = p[idx]
        if si == UNSEEN_SUPPORT:  # a hidden top at the object's lowest seen points, under its footprint
            sid = f"unseen_{k}"
            z_base = float(np.percentile(q[:, 2], 2))
            cx, cy, sx, sy, yaw = _min_area_rect(q[:, :2])
            pad = cfg.hidden_top_pad
            poly = rect_polygon(cx, cy, sx + pad, sy + pad, yaw)
            surfaces.append(Surface(sid, sid, z_base, poly, np.zeros(4, bool), (cx, cy, yaw), None))
            furniture.append(Furniture(sid, "scan", (Solid(sid, "box", (cx, cy, z_base / 2),
                                                           (sx + pad, sy + pad, z_base), yaw),),
                                       (sid,), poly, ("-y", "+x", "+y", "-x"), z_base))
            info_supports.append({"id": sid, "height_above_floor": round(z_base, 4),
                                  "area_m2": round(polygon_area(poly), 4),
                                  "outline": _to_input_list(np.c_[poly, np.full(4, z_base)], to_input),
                                  "owner": sid, "seen": False})
            warnings.append(f"{src}: object_{k} rests on a surface the scan does not show; assumed at its "
                            f"lowest seen point, {z_base:.2f} m above the floor")
            log.warning(warnings[-1])
        else:
            z_base = _stack_base(p, objects_pts, k, 0.0 if si < 0 else supports[si].z, cfg)
            sid = FLOOR if si < 0 else sup_ids[si]
        noise = depth_noise(q, eyes, cfg.noise_k)
        view = _view_direction(q, eyes, tree_all, cfg)
        vol, com, foot, top = _complete(q, z_base, view, cfg.column, top_radius=cfg.top_radius, noise=noise,
                                        trim=cfg.foot_trim_pct)
        cx, cy, sx, sy, yaw = _min_area_rect(foot)
        hz = top - z_base
        name = f"object_{k}"
        obj = ObjectSpec(name, "box", (sx, sy, hz), (cx, cy, z_base + hz / 2), tuple(map(float, com)), yaw,
                         sid, vol, density, None, friction, cfg.cd, "scan")
        # an object at rest has its centre of mass over its support: where the seen outline misses it (the
        # object hides the board's corner or back), the support reaches under it
        reach_under = partial(_reach_under, surfaces, si, panels[si] if si >= 0 else [], foot, cfg=cfg)
        cyl = cylinder(q, z_base, noise, cfg)
        if cyl is not None:  # an upright cylinder: its axis and radius from the visible arc (shapes.py)
            bx, by, br, _ = cyl
            c = (bx, by, z_base + hz / 2)
            obj = ObjectSpec(name, "cylinder", (2 * br, 2 * br, hz), c, c, 0.0, sid, math.pi * br * br * hz,
                             density, None, friction, cfg.cyl_cd, "scan")
            com = np.array(c)
        reach_under(com, 0.5 * min(obj.size[0], obj.size[1]))
        ball = _ball(q, z_base, view, noise, np.asarray(surfaces[1 + si].polygon) if si >= 0 else None, cfg)
        if ball is not None:  # the whole sphere, seen side and hidden side: its volume and centre of mass
            bx, by, br = ball
            c = (bx, by, z_base + br)
            obj = ObjectSpec(name, "sphere", (2 * br, 2 * br, 2 * br), c, c, 0.0, sid,
                             4.0 / 3.0 * math.pi * br ** 3, density, None, friction, cfg.ball_cd, "scan")
            reach_under(np.array(c), br)
            log.info("%s: %s is a ball, r %.3f m, centre (%.3f, %.3f, %.3f)", src, name, br, *c)
        objects.append(obj)
        lab_v[idx] = k
    return objects

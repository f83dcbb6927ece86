"""The human disturbance field (the seed's section III-B): passers-by whose hands and feet knock objects.

Registered as ``fields.FIELDS["human"]`` on import. ``human_field(scene, geom, params, cfg) -> Load`` is pure
jnp and runs inside the jitted ``pipeline.score``.

Pipeline
--------
1. **Walkable floor** (``walkable_grid``): occupancy columns free from ``floor_clearance_m`` up to
   ``person_height_m`` (``walkable.free_columns``) and inside the room (the floor polygon), max-pooled to
   ``cell_m`` path cells (a coarse cell is free only when all its columns are), then eroded by
   ``body_radius_m`` (``walkable.erode_disk``): where a person's centre can be.
2. **Primary motion** (``paths.primary_field``): soft shortest paths (temperature ``params.path_temperature``)
   between random walkable cells, ``cfg.human.n_sources`` stratified sources drawn with the fixed key
   ``PRNGKey(cfg.human.seed)``: expected visits of each cell per trip and an 8-bin walking-direction
   histogram.
3. **Secondary motion** (``limb_hits``): for each walked cell x and walking direction ``u_w`` both hands
   (feet) move along lines at ``+-lateral_offset`` from the walking line (``body.default_body_model()``,
   derived from real motion capture), and a swinging limb reaches up to ``*_reach_m`` further out. An object
   is hit when its footprint (half its width across ``u_w``, plus the limb radius) overlaps that lateral band;
   along the line a triangular kernel of half-width one step counts each pass once. This is the convolution of
   the visit field with the limb kernel, evaluated exactly at each object (a direct sum on device over the
   kernel's support only: the few grid lines through the object across which a limb passes, ``_limb_passes``;
   cheaper than a full-grid FFT for tens of objects). It is zero wherever no walkable cell lies
   within ``lateral_offset + reach + r_limb + half width`` (+ half a cell of kernel softness): the centre of a
   large table is out of reach. Heights: a limb hits an object only when its height band (the mocap 5-95 %
   band, padded by ``*_band_pad_m``) overlaps the object's vertical extent; the share of the band that does is
   the chance the limb is at a hitting height (hands 0.65-0.98 m, feet 0-0.15 m by default: objects above ~1 m
   and objects under a table are never hit).
4. **Per hit** the limb's speed bins (mocap speed histogram x ``params.motion_scale``) and swing directions
   (relative to walking) give the push direction ``d`` and the work ``physics.impact_work(m_limb = params.
   hand_mass / params.foot_mass, speed, geom.mass, lever = hit height - COM height, geom.inertia,
   params.restitution)``: ``w_slide = W_trans`` toward ``d``; ``w_tip = W_rot`` toward ``d`` when the blow
   lands above the COM, else toward the opposite bin (a blow below the COM tips the object toward the limb) as
   a separate sample with no sliding work.

Rate semantics (``Load.weight``)
--------------------------------
A *pass* is one trip between two uniformly random walkable cells of the same walkable part (the primary
field's normalisation). ``R_k = sum_{d,s}`` expected limb hits on object ``k`` per pass (hands and feet,
all directions and speed bins). The weights are probabilities per pass: ``weight = rate x (1 - exp(-R)) / R``
(Poisson: the chance of at least one hit, split over (direction, speed) samples in proportion to their rates),
so their sum over a blow's samples is <= 1. The only double count is a blow below the COM that both slides
and tips its object (its two samples are added, a union bound), negligible at the small per-pass rates.
``agitation`` is 0 (a single pass). ``p_fall`` is then the probability per pass that the object leaves its
support; ``1 - (1 - p_fall)^N`` is the chance over N passes.
"""
from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from fallrisk_jax.config import Config
from fallrisk_jax.engine import fields as _fields
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import Geometry, impact_work
from fallrisk_jax.errors import InputError
from fallrisk_jax.human.body import DEFAULT as _BODY
from fallrisk_jax.human.body import BodyKernel
from fallrisk_jax.human.paths import FloorGrid, VisitField, primary_field
from fallrisk_jax.human.walkable import erode_disk, free_columns
from fallrisk_jax.report.atomic import write_savefig_atomic
from fallrisk_jax.scene.device import FAR, Scene

Array = jax.Array
N_WALK = 8  # walking-direction bins of the primary field (45 deg)

__all__ = ["human_field", "walkable_grid", "human_primary", "limb_hits", "check_walkable", "write_figures",
           "WalkGrid"]


class WalkGrid(NamedTuple):
    walk: Array  # [Xc, Yc] bool: a person's centre fits
    origin: Array  # [2] xy corner of cell (0, 0)
    cell: float  # metres per path cell (static)


def _pool_factor(cfg: Config) -> int:
    return max(1, int(round(cfg.human.cell_m / cfg.grid.voxel_size_m)))


def walkable_grid(scene: Scene, cfg: Config) -> WalkGrid:
    """Walkable path cells from the occupancy grid (pure jnp, static shapes)."""
    h = cfg.human
    vs = cfg.grid.voxel_size_m
    grid = scene.grid
    free = free_columns(grid.occupancy, vs, 0, h.person_height_m, h.floor_clearance_m)  # [X, Y]
    X, Y = free.shape
    # inside the room: the floor polygon (build_scene stores it with FAR added to its offsets)
    dt = grid.origin.dtype
    cx = grid.origin[0] + (jnp.arange(X, dtype=dt) + 0.5) * vs
    cy = grid.origin[1] + (jnp.arange(Y, dtype=dt) + 0.5) * vs
    s = scene.surfaces
    floor = s.valid & s.unbounded
    nx, ny = s.normal[..., 0], s.normal[..., 1]  # [Ns, P]
    proj = nx[:, :, None, None] * cx[None, None, :, None] + ny[:, :, None, None] * cy[None, None, None, :]
    inside = jnp.all(proj <= (s.offset - FAR)[:, :, None, None] + 1e-4, axis=1)  # [Ns, X, Y]
    in_room = jnp.where(jnp.any(floor), jnp.any(inside & floor[:, None, None], axis=0), True)
    free = free & in_room
    f = _pool_factor(cfg)
    Xc, Yc = -(-X // f), -(-Y // f)
    free = jnp.pad(free, ((0, Xc * f - X), (0, Yc * f - Y)), constant_values=False)
    coarse = jnp.all(free.reshape(Xc, f, Yc, f), axis=(1, 3))
    cell = f * vs
    walk = erode_disk(coarse, h.body_radius_m / cell, outside=False)
    return WalkGrid(walk, grid.origin[:2], cell)


def human_primary(scene: Scene, params: Params, cfg: Config) -> tuple[WalkGrid, VisitField]:
    """Walkable grid and the primary motion field on it (visits per pass, walking directions)."""
    wg = walkable_grid(scene, cfg)
    dtype = scene.objects.com.dtype
    fg = FloorGrid(wg.walk, jnp.ones(wg.walk.shape, dtype), wg.cell)
    key = jax.random.PRNGKey(cfg.human.seed)
    vf = primary_field(fg, key, params.path_temperature.astype(dtype), n_sources=cfg.human.n_sources,
                      tol=cfg.human.path_tol, lin_rtol=cfg.human.path_lin_rtol)
    anyw = jnp.any(wg.walk)
    vf = VisitField(jnp.where(anyw & wg.walk, vf.visits, 0.0), jnp.where(anyw, vf.directions, 0.0),
                    vf.n_trips)
    return wg, vf


def _walk_dirs(dtype) -> tuple[Array, Array, np.ndarray]:
    ang = np.arange(N_WALK) * 2 * np.pi / N_WALK
    u = jnp.asarray(np.stack([np.cos(ang), np.sin(ang)], -1), dtype)
    n = jnp.asarray(np.stack([-np.sin(ang), np.cos(ang)], -1), dtype)
    step = np.where(np.arange(N_WALK) % 2 == 1, math.sqrt(2.0), 1.0)
    return u, n, step


def _soft_box(q, lo, hi, ramp):
    """1 inside [lo, hi], linear ramps of width ``ramp`` centred on the ends (a partition-of-unity edge)."""
    a = jnp.clip((q - lo) / ramp + 0.5, 0.0, 1.0)
    b = jnp.clip((hi - q) / ramp + 0.5, 0.0, 1.0)
    return a * b


# The limb kernel's support is a strip one step wide along the walking direction: only the cells of a few grid
# lines through each object add to its sum. Walking directions w and w + 4 cross the same lines (|along| and
# |perp| agree), so 4 line families cover the 8 directions. Family f: cell (i, j) = m (A, C) + t (B, D)
# for the line index m and the position t along the line (``_FAMILY_LINES[f] = (A, B, C, D)``); an object at
# fractional cell coordinates (qx, qy) (its cell's centre at integers) lies on line m = q_f = (qx, qy) .
# ``_FAMILY_Q[f]``. The kernel is nonzero only where |along| < step * cell, i.e. |m - q_f| < 1 (straight) or
# < 2 (diagonal): the lines round(q_f) + -3 .. 3 hold every such cell (with a margin for rounding).
_FAMILY_LINES = np.array([(1, 0, 0, 1),     # w = 0, 4 (along x): lines of constant i, t = j
                          (0, 1, 1, -1),    # w = 1, 5 (along x = y): lines of constant i + j, t = i
                          (0, 1, 1, 0),     # w = 2, 6 (along y): lines of constant j, t = i
                          (0, 1, 1, 1)],    # w = 3, 7 (along y = -x): lines of constant j - i, t = i
                         dtype=np.int32)
_FAMILY_Q = np.array([(1, 0), (1, 1), (0, 1), (-1, 1)], dtype=np.int32)
_N_CAND = 3


def _limb_passes(points: Array, half_width: Array, visits: Array, dirs: Array, origin: Array, cell: float,
                 parts) -> list[Array]:
    """``[K, 8]`` expected limb passes per trip for each ``(lateral [], reach, radius)`` of ``parts`` (see
    ``limb_hits``): the direct sum over the cells of the kernel's support only (the lines of ``_FAMILY_LINES``
    through each object), the geometry shared by the parts and by the walking directions w and w + 4."""
    dtype = visits.dtype
    X, Y = visits.shape
    L = max(X, Y)
    u, n, step = _walk_dirs(dtype)
    fl = jnp.asarray(_FAMILY_LINES)
    qx = lax.stop_gradient((points[:, 0] - origin[0]) / cell - 0.5)      # [K] fractional cell coordinates
    qy = lax.stop_gradient((points[:, 1] - origin[1]) / cell - 0.5)
    fq = _FAMILY_Q.astype(np.float32)
    q = qx[:, None] * fq[None, :, 0] + qy[:, None] * fq[None, :, 1]       # [K, 4]
    m = jnp.round(q).astype(jnp.int32)[:, :, None] + jnp.arange(-_N_CAND, _N_CAND + 1, dtype=jnp.int32)
    m = m[..., None]                                                       # [K, 4, C, 1]
    t = jnp.arange(L, dtype=jnp.int32)                                     # [L]
    ii = m * fl[None, :, None, None, 0] + t * fl[None, :, None, None, 1]   # [K, 4, C, L]
    jj = m * fl[None, :, None, None, 2] + t * fl[None, :, None, None, 3]
    ok = (ii >= 0) & (ii < X) & (jj >= 0) & (jj < Y)
    ic, jc = jnp.clip(ii, 0, X - 1), jnp.clip(jj, 0, Y - 1)
    rx = points[:, 0, None, None, None] - (origin[0] + (ic.astype(dtype) + 0.5) * cell)
    ry = points[:, 1, None, None, None] - (origin[1] + (jc.astype(dtype) + 0.5) * cell)
    f = np.arange(4)
    uf, nf = u[f][None, :, None, None], n[f][None, :, None, None]        # [1, 4, 1, 1, 2]
    along = rx * uf[..., 0] + ry * uf[..., 1]
    perp = rx * nf[..., 0] + ry * nf[..., 1]
    lon = jnp.maximum(1.0 - jnp.abs(along) / (jnp.asarray(step[f], dtype)[None, :, None, None] * cell), 0.0)
    wch = jnp.asarray(np.stack([f, f + 4], -1))[None, :, None, None, :]   # [1, 4, 1, 1, 2]: w, w + 4
    flow = visits[ic[..., None], jc[..., None]] * dirs[ic[..., None], jc[..., None], wch]   # [K, 4, C, L, 2]
    flow = jnp.where(ok[..., None], flow * lon[..., None], 0.0)
    hw = jnp.stack([half_width[:, :4], half_width[:, 4:]], -1)[:, :, None, None, :]        # [K, 4, 1, 1, 2]
    out = []
    for lateral, reach, radius in parts:
        r_eff = hw + radius
        lo = lateral - r_eff
        hi = lateral + reach + r_eff
        lat = _soft_box(perp[..., None], lo, hi, cell) + _soft_box(-perp[..., None], lo, hi, cell)
        s = jnp.sum(flow * lat, axis=(2, 3))                               # [K, 4, 2]
        out.append(jnp.concatenate([s[..., 0], s[..., 1]], axis=1))        # [K, 8]
    return out


def limb_hits(points: Array, half_width: Array, visits: Array, dirs: Array, origin: Array, cell: float,
              lateral: Array, reach: float, radius: float) -> Array:
    """``[K, 8]`` expected passes of a limb (both sides) over each object per trip, by walking direction.

    points [K, 2] object centres; half_width [K, 8] half the object's width across walking direction w;
    visits [X, Y], dirs [X, Y, 8] the primary field on cells of size ``cell`` from ``origin``.
    """
    return _limb_passes(points, half_width, visits, dirs, origin, cell, [(lateral, reach, radius)])[0]


def _height_hit(base, top, z_com, k: BodyKernel, pad: float):
    """(share of the limb's height band at which it meets the object [K], lever of the blow [K])."""
    lo, hi = k.height_lo.astype(base.dtype), k.height_hi.astype(base.dtype)
    a = jnp.maximum(lo, base - pad)
    b = jnp.minimum(hi, top + pad)
    share = jnp.clip((b - a) / jnp.maximum(hi - lo, 1e-6), 0.0, 1.0)
    z_hit = jnp.clip(0.5 * (a + b), base, top)
    return share, z_hit - z_com


def _swing_map(D: int) -> np.ndarray:
    """``[8 walk, 8 swing, D]`` one-hot: push direction bin of (walking direction, swing angle)."""
    m = np.zeros((N_WALK, 8, D))
    for w in range(N_WALK):
        for j in range(8):
            ang = (w + j) * 360.0 / 8
            m[w, j, int(round(ang / (360.0 / D))) % D] = 1.0
    return m


def _half_widths(geom, D: int) -> Array:
    """``[K, 8]`` half the objects' widths across the 8 walking directions (from the D direction bins)."""
    idx = np.arange(N_WALK) * D // N_WALK
    if not np.all(idx * N_WALK == np.arange(N_WALK) * D):
        return 0.5 * geom.width[:, np.round(np.arange(N_WALK) * D / N_WALK).astype(int) % D]
    return 0.5 * geom.width[:, idx]


def _limb_load(scene, geom, params, cfg, passes, kernel: BodyKernel, m_limb, pad):
    """(rate [K, D, S], W_trans [K, S], W_rot [K, S], above [K]) for one body part from its ``passes``
    [K, 8] (``limb_hits``)."""
    D = cfg.physics.n_directions
    dtype = geom.mass.dtype
    obj = scene.objects
    share, lever = _height_hit(obj.base_z, obj.base_z + geom.height, geom.z_com, kernel, pad)
    rate_dir = jnp.einsum("kw,j,wjd->kd", passes * share[:, None], kernel.swing_weights.astype(dtype),
                          jnp.asarray(_swing_map(D), dtype))
    rate = rate_dir[:, :, None] * kernel.speed_weights.astype(dtype)[None, None, :]
    speed = kernel.speed_bins.astype(dtype) * params.motion_scale
    w_t, w_r = impact_work(m_limb, speed[None, :], geom.mass[:, None], lever[:, None], geom.inertia[:, None],
                           params.restitution)
    # a struck ball ends up rolling (friction turns its slip into spin): mobility of W_trans moves it on
    return rate, w_t * geom.mobility[:, None], w_r, jnp.broadcast_to((lever >= 0)[:, None], w_t.shape)


def _load_from_primary(scene, geom, params, cfg, wg, vf) -> _fields.Load:
    h = cfg.human
    D = cfg.physics.n_directions
    dtype = geom.mass.dtype
    # both limbs' passes in one direct sum (the kernel's support and geometry shared)
    hand, foot = _limb_passes(
        scene.objects.com[:, :2], _half_widths(geom, D), vf.visits.astype(dtype), vf.directions.astype(dtype),
        wg.origin.astype(dtype), wg.cell,
        [(_BODY.hand.lateral_offset.astype(dtype), h.hand_reach_m, h.hand_radius_m),
         (_BODY.foot.lateral_offset.astype(dtype), h.foot_reach_m, h.foot_radius_m)])
    parts = [_limb_load(scene, geom, params, cfg, hand, _BODY.hand, params.hand_mass, h.hand_band_pad_m),
             _limb_load(scene, geom, params, cfg, foot, _BODY.foot, params.foot_mass, h.foot_band_pad_m)]
    rate = jnp.concatenate([p[0] for p in parts], axis=2)  # [K, D, S]
    w_t = jnp.concatenate([p[1] for p in parts], axis=1)  # [K, S]
    w_r = jnp.concatenate([p[2] for p in parts], axis=1)
    above = jnp.concatenate([p[3] for p in parts], axis=1).astype(rate.dtype)
    R = jnp.sum(rate, axis=(1, 2))
    safe = jnp.where(R > 1e-12, R, 1.0)
    scale = jnp.where(R > 1e-12, -jnp.expm1(-safe) / safe, 1.0)
    weight = rate * scale[:, None, None]
    weight = jnp.where(scene.objects.valid[:, None, None], weight, 0.0)
    w_t = jnp.broadcast_to(w_t[:, None, :], weight.shape)
    w_r = jnp.broadcast_to(w_r[:, None, :], weight.shape)
    above_b = above[:, None, :]
    # samples 0..S-1: push toward d (sliding; tipping too when the blow is above the COM)
    # samples S..2S-1: a blow below the COM tips the object the other way (toward the limb)
    opp_w = jnp.roll(weight, D // 2, axis=1) * (1.0 - above_b)
    return _fields.Load(
        weight=jnp.concatenate([weight, opp_w], axis=2),
        w_slide=jnp.concatenate([w_t, jnp.zeros_like(w_t)], axis=2),
        w_tip=jnp.concatenate([w_r * above_b, w_r * (1.0 - above_b)], axis=2),
        agitation=jnp.asarray(0.0, weight.dtype),
    )


def human_field(scene: Scene, geom: Geometry, params: Params, cfg: Config) -> _fields.Load:
    """The human disturbance ``Load`` ``[K, D, 2 S]`` (see the module docstring for its rate semantics)."""
    wg, vf = human_primary(scene, params, cfg)
    return _load_from_primary(scene, geom, params, cfg, wg, vf)


_fields.register_field("human", human_field)


# ------------------------------------------------------------------------------------------------ host side
_walk_jit = jax.jit(lambda scene, cfg: walkable_grid(scene, cfg).walk, static_argnames=("cfg",))


def check_walkable(scene_or_spec, cfg: Config) -> int:
    """Host check before jit: raise ``InputError`` (one line) when the scene has no walkable floor cell.

    Accepts a ``Scene`` or a ``SceneSpec``; returns the number of walkable path cells.
    """
    from fallrisk_jax.scene.device import build_scene

    scene = scene_or_spec if isinstance(scene_or_spec, Scene) else build_scene(scene_or_spec, cfg)
    n = int(np.asarray(_walk_jit(scene, cfg)).sum())
    if n == 0:
        name = getattr(scene_or_spec, "name", "the scene")
        raise InputError(f"{name}: no walkable floor for the human field (no spot "
                         f"{2 * cfg.human.body_radius_m:.2f} m wide is free up to "
                         f"{cfg.human.person_height_m} m inside the room); give a room with "
                         f"free floor, lower human.body_radius_m, or score --field earthquake/wind")
    return n


@partial(jax.jit, static_argnames=("cfg",))
def _maps(scene, params, cfg):
    wg, vf = human_primary(scene, params, cfg)
    return wg.walk, wg.origin, vf.visits, vf.directions


def limb_rate_map(visits: np.ndarray, dirs: np.ndarray, cell: float, kernel: BodyKernel, reach: float,
                  radius: float) -> np.ndarray:
    """``[X, Y]`` expected limb passes per trip over a point probe at each cell (FFT convolution, host)."""
    from scipy.signal import fftconvolve

    lat = float(kernel.lateral_offset)
    rad = int(math.ceil((lat + reach + radius + 2 * cell) / cell))
    off = np.arange(-rad, rad + 1) * cell
    dx, dy = np.meshgrid(off, off, indexing="ij")
    out = np.zeros(visits.shape)
    ang = np.arange(N_WALK) * 2 * np.pi / N_WALK
    lo, hi = lat - radius, lat + reach + radius
    sb = lambda q: np.clip((q - lo) / cell + 0.5, 0, 1) * np.clip((hi - q) / cell + 0.5, 0, 1)  # noqa: E731
    for w in range(N_WALK):
        u = np.array([np.cos(ang[w]), np.sin(ang[w])])
        n = np.array([-u[1], u[0]])
        step = math.sqrt(2.0) if w % 2 else 1.0
        along = dx * u[0] + dy * u[1]
        perp = dx * n[0] + dy * n[1]
        lon = np.maximum(1 - np.abs(along) / (step * cell), 0)
        ker = lon * (sb(perp) + sb(-perp))
        out += fftconvolve(visits * dirs[..., w], ker, mode="same")
    return np.maximum(out, 0.0)


def write_figures(target_dir, spec, cfg: Config, params: Params) -> list[Path]:
    """``human_primary.png`` (visits per pass with walking-direction axes, the seed's Fig. 5) and
    ``human_limbs.png`` (limb passes per pass at hand and foot heights, Fig. 7). Host only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fallrisk_jax.geom2d import rect_polygon
    from fallrisk_jax.scene.device import build_scene

    check_walkable(spec, cfg)
    scene = build_scene(spec, cfg)
    walk, origin, visits, dirs = (np.asarray(x, np.float64) for x in _maps(scene, params, cfg))
    cell = _pool_factor(cfg) * cfg.grid.voxel_size_m
    X, Y = visits.shape
    ext = [origin[0], origin[0] + X * cell, origin[1], origin[1] + Y * cell]
    target = Path(target_dir)
    target.mkdir(parents=True, exist_ok=True)
    out = []

    def save(fig, name):
        out.append(target / name)
        write_savefig_atomic(fig, out[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)

    def furniture(ax):
        for f in spec.furniture:
            for s in f.solids:
                p = rect_polygon(s.center[0], s.center[1], s.size[0], s.size[1], s.yaw)
                ax.fill(p[:, 0], p[:, 1], facecolor="none", edgecolor="0.3", lw=0.6)
        for o in spec.objects:
            ax.plot(o.center[0], o.center[1], "k.", ms=3)

    fig, ax = plt.subplots(figsize=(6, 6))
    im = ax.imshow(np.where(walk > 0, visits, np.nan).T, origin="lower", extent=ext, cmap="viridis")
    fig.colorbar(im, ax=ax, shrink=0.8, label="expected visits per pass")
    # principal walking axis per cell (the histogram is symmetric: headless arrows)
    ang = np.arange(N_WALK) * 2 * np.pi / N_WALK
    c2 = np.tensordot(dirs, np.cos(2 * ang), axes=([2], [0]))
    s2 = np.tensordot(dirs, np.sin(2 * ang), axes=([2], [0]))
    th = 0.5 * np.arctan2(s2, c2)
    mag = np.hypot(c2, s2) * (visits > 0)
    st = max(1, X // 30)
    ix, iy = np.meshgrid(np.arange(0, X, st), np.arange(0, Y, st), indexing="ij")
    px = origin[0] + (ix + 0.5) * cell
    py = origin[1] + (iy + 0.5) * cell
    m = mag[ix, iy]
    ax.quiver(px, py, m * np.cos(th[ix, iy]), m * np.sin(th[ix, iy]), color="w", pivot="mid",
              headwidth=1, headlength=0, headaxislength=0, scale=1.2 / (st * cell), scale_units="xy",
              width=0.003)
    furniture(ax)
    ax.set_title(f"{spec.name}: primary motion (T = {float(params.path_temperature):.3g})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    save(fig, "human_primary.png")

    h = cfg.human
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (name, k, reach, rad) in zip(axes, [("hands", _BODY.hand, h.hand_reach_m, h.hand_radius_m),
                                                ("feet", _BODY.foot, h.foot_reach_m, h.foot_radius_m)],
                                         strict=True):
        rmap = limb_rate_map(visits, dirs, cell, k, reach, rad)
        im = ax.imshow(rmap.T, origin="lower", extent=ext, cmap="magma")
        fig.colorbar(im, ax=ax, shrink=0.8, label="limb passes per pass")
        furniture(ax)
        ax.set_title(f"{name} at {float(k.height_lo):.2f}-{float(k.height_hi):.2f} m")
        ax.set_xlabel("x (m)")
    save(fig, "human_limbs.png")
    return out

"""The wind field's physics (``fields.wind`` wraps it into a ``Load``): the reference wind of physics-sim.md.

The reference (what "wind of 12 m/s" means in the stored truth and the validator): a horizontal drag
``1/2 rho C_d A |v|^2`` at every object's centre, ``C_d`` 1.05 for boxes, 0.9 for cylinders (the scene's
``cd``), ``A`` its area normal to the wind; the direction uniform over the circle per trial (or a given one
+- ``jitter_deg``); the speed ``U G(t)``, ``G = max(0, 1 + 0.25 g(t))`` with g an Ornstein-Uhlenbeck process
(unit variance, 0.4 s correlation time), ramped over 0.3 s, for 3 s; five upwind shelter rays, each that meets
something within 1 m removing a fifth of the drag. The closed forms here follow that definition:

* ``exposure``: the same five rays (the centre, +-``ray_offset`` of the half-width across the wind and of the
  half-height), cast upwind ``ray_length_m`` against the scene's solids exactly (``ray_distance``).
* Tip or slide: a force at the centre of mass of a rigid block on a flat support tips it (at
  ``F h = m g d``) only if that comes before sliding (at ``F = mu m g``), ``d / h < mu``; a block that slides
  never tips (in its sliding frame the load on it is the friction, ``mu m g``, whose moment ``mu m g h``
  stays below ``m g d``).
  The Load is the mixture of the two modes, weighted by a soft indicator of ``m g d / h >= mu m g`` (ratio
  form, softness ``wind_tau``). A ball only rolls.
* Tipping: at the gust's effective peak for a rocking block of rate ``p = sqrt(g h / rho_O^2)`` (``rho_O^2 =
  I_O / m`` about the pivot edge): the largest threshold the linearised rocking block under the reference
  gusts still goes over (``data/gust_tables.json``, ``scripts/derive_wind_tables.py``): a slow block cannot
  follow the gust's brief spikes. Work ``(F h / m g d) x B_tip`` at that gust.
* Sliding: a Coulomb block under the reference gusts travels ``A Psi(c)`` (``A = F_mean / m``, ``c^2 = mu g /
  A``; the same tables), a ball ``5/7`` of it against its rolling resistance; worth ``mu m g`` per metre
  against the sliding barrier ``mu m g s``.
* A toppled cylinder (``Release.roll_off``): lying on its side with its axis about along the wind, it rolls
  freely (the reference's cylinders have no rolling friction) and drifts across the wind for the rest of the
  trial; it rolls off an open side at +-90 deg with the probability that its drift in that sense beats the
  side's edge distance (``lying_roll_off``, the Load's ``agitation``; the drift's distribution measured on
  the validator: ``data/wind_roll.json``, ``scripts/derive_wind_roll.py``). Before, the wind had no
  agitation: a cylinder toppled toward a wall, or along an edge, stayed exactly where it landed.

Each object's gust sample ``s`` is the quantile ``(s + 1/2) / n_speed`` of its distribution (the same level at
every object: a strong gust is strong everywhere); the risk indicator compares them with the barriers at the
softness ``wind_tau`` (no softer than the samples' spacing needs).
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fallrisk_jax.config import Config
from fallrisk_jax.engine.ordered import ordered_mean
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import Geometry, barriers, directions, per_open_side, safe_sqrt
from fallrisk_jax.errors import InputError
from fallrisk_jax.scene.device import BOX, FAR, SPHERE, Scene, Solids

Array = jax.Array
TABLES = Path(__file__).resolve().parents[1] / "data" / "gust_tables.json"
ROLL = Path(__file__).resolve().parents[1] / "data" / "wind_roll.json"
# the reference gust process the tables were derived for, as config keys (``tables_for`` checks them)
PROCESS_KEYS = {"duration": "duration_s", "gust": "gust_frac", "tau": "gust_time_s"}


def direction_weights(n: int, direction_deg: float | None, jitter_deg: float) -> np.ndarray:
    """``[n]`` probability of each direction bin: uniform, or a +-jitter window around a direction."""
    if direction_deg is None:
        return np.full(n, 1.0 / n)
    width = 360.0 / n
    fine = direction_deg + np.linspace(-jitter_deg, jitter_deg, 721)  # the jitter window, finely sampled
    idx = np.round(np.mod(fine, 360.0) / width).astype(int) % n
    w = np.bincount(idx, minlength=n).astype(float)
    return w / w.sum()


@lru_cache(maxsize=4)
def _load(path: str) -> dict:
    return json.loads(Path(path).read_text())


def _at_levels(rows: np.ndarray, levels: np.ndarray, n: int) -> np.ndarray:
    """``[R, L] -> [R, n]``: quantile functions tabulated at ``levels``, read at the midpoints ``(i + 1/2) /
    n``."""
    q = (np.arange(n) + 0.5) / n
    return np.stack([np.interp(q, levels, r) for r in np.atleast_2d(rows)])


def tables_for(cfg: Config) -> dict[str, np.ndarray]:
    """The gust tables at the config's ``n_speed`` levels: ``peak [S]`` (max of G), ``tip_rate [R]``, ``tip
    [R, S]``, ``slide_c [C]``, ``slide [C, S]``. The tables describe one gust process; a config whose
    ``wind.duration_s``, ``gust_frac`` or ``gust_time_s`` differs is refused (re-derive them)."""
    d = _load(str(TABLES))
    w = cfg.wind
    for key, name in PROCESS_KEYS.items():
        if abs(getattr(w, name) - d["process"][key]) > 1e-9:
            raise InputError(f"wind.{name} = {getattr(w, name)} but the gust tables ({TABLES.name}) are for "
                             f"{d['process'][key]}; use {d['process'][key]}, or re-derive the tables with "
                             f"scripts/derive_wind_tables.py for that process")
    lv = np.asarray(d["levels"])
    S = w.n_speed
    return {"peak": _at_levels(np.asarray(d["peak"]), lv, S)[0],
            "tip_rate": np.asarray(d["tip_rate"]), "tip": _at_levels(np.asarray(d["tip"]), lv, S),
            "slide_c": np.asarray(d["slide_c"]), "slide": _at_levels(np.asarray(d["slide"]), lv, S)}


def gust_peak_factors(cfg: Config) -> np.ndarray:
    """``[S]`` the peak gust factor ``max_t G(t)`` of the reference gusts at the quantile midpoints (what a
    quasi-static body meets; a rocking block meets its ``tip`` row, lower)."""
    return tables_for(cfg)["peak"]


@lru_cache(maxsize=16)
def _sample_softness(n_speed: int, *process: float) -> float:
    d = _load(str(TABLES))
    lv = np.asarray(d["levels"])
    tip = _at_levels(np.asarray(d["tip"]), lv, n_speed)
    gaps = np.diff(2.0 * np.log(tip[:, n_speed // 4: n_speed - n_speed // 4]), axis=1)
    return float(np.median(gaps))


def wind_tau(params: Params, cfg: Config) -> Array:
    """The wind's indicator softness: ``params.tau``, but no softer than its gust samples need.

    The samples are quantiles of each object's own response to the reference gusts, so the indicator need
    only smooth between neighbouring samples: its softness is the median gap in log work between adjacent
    samples (``2 dlog G*`` over the central half of the tip table; 0.049 at 16 samples), so that each
    sample's step spans a few neighbours (p_fall smooth in the parameters, gradients that do not vanish
    between samples: a quarter of it stalls ``fallrisk fit``) while blurring the distribution by about one
    sample. ``params.tau`` (0.25) blurs what the samples already hold: a bottle that MuJoCo topples in every
    one of 60 trials got 0.73. In the ``difference`` mode (``tau`` in joules) ``params.tau`` is used as
    it is."""
    if cfg.risk.indicator != "ratio":
        return params.tau
    tables_for(cfg)  # the process check
    soft = _sample_softness(cfg.wind.n_speed, cfg.wind.duration_s, cfg.wind.gust_frac, cfg.wind.gust_time_s)
    return jnp.minimum(params.tau, soft)


def _monotone_slopes(f: np.ndarray, dx: float) -> np.ndarray:
    """``[N, S]`` Fritsch-Carlson slopes of the columns of ``f`` on a uniform grid: the cubic Hermite through
    them is C^1 and keeps each column's monotonicity (no overshoot)."""
    d = np.diff(f, axis=0) / dx  # [N - 1, S]
    m = np.zeros_like(f)
    m[0], m[-1] = d[0], d[-1]
    m[1:-1] = np.where(d[:-1] * d[1:] > 0, 0.5 * (d[:-1] + d[1:]), 0.0)
    flat = d == 0
    m[:-1][flat] = 0.0
    m[1:][flat] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = m[:-1] / d, m[1:] / d
        r = np.hypot(a, b)
        k = np.where(np.isfinite(r) & (r > 3.0), 3.0 / r, 1.0)
    m[:-1] *= np.where(flat, 1.0, k)
    m[1:] *= np.where(flat, 1.0, k)
    return m


def _c1_table(xp: np.ndarray, fp: np.ndarray, n: int = 0) -> tuple[float, float, np.ndarray, np.ndarray]:
    """``(x0, dx, f, slopes)``: ``fp [len(xp), S]`` on a uniform grid (``xp`` itself, or ``n`` points by
    linear resampling) for ``_interp_c1``."""
    if n:
        x = np.linspace(xp[0], xp[-1], n)
        fp = np.stack([np.interp(x, xp, fp[:, s]) for s in range(fp.shape[1])], axis=1)
        xp = x
    dx = float(xp[1] - xp[0])
    return float(xp[0]), dx, fp, _monotone_slopes(fp, dx)


def _interp_c1(x: Array, table: tuple[float, float, np.ndarray, np.ndarray]) -> Array:
    """``x [...]`` -> ``[..., S]``: the monotone cubic Hermite through the table (held at its ends). C^1, so
    gradients do not jump at the table's nodes (finite differences agree with them)."""
    x0, dx, f, m = table
    n = f.shape[0]
    t = jnp.clip((x - x0) / dx, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(t), 0, n - 2).astype(jnp.int32)
    u = (t - i)[..., None]
    fj, mj = jnp.asarray(f, x.dtype), jnp.asarray(m * dx, x.dtype)
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * fj[i] + (u3 - 2 * u2 + u) * mj[i] + (3 * u2 - 2 * u3) * fj[i + 1]
            + (u3 - u2) * mj[i + 1])


def ray_distance(o: Array, v: Array, solids: Solids) -> Array:
    """``[R, Q]``: how far along each horizontal ray ``o [R, 3] + t (v [R, 2], 0)`` (``|v| = 1``, ``t >= 0``)
    it meets each solid (a box turned by its yaw, an upright cylinder, a ball), as MuJoCo's ``mj_ray`` gives
    it: where it enters, or, from inside, where it leaves; ``inf`` where it misses (or the solid is
    padding)."""
    c, half = solids.center[None], solids.half[None]  # [1, Q, 3]
    p = o[:, None, :] - c  # [R, Q, 3]
    vx, vy = v[:, None, 0], v[:, None, 1]  # [R, 1]
    # box: slabs in its own frame (a horizontal ray meets it only within its height)
    cy, sy = jnp.cos(solids.yaw)[None], jnp.sin(solids.yaw)[None]
    px, py = cy * p[..., 0] + sy * p[..., 1], -sy * p[..., 0] + cy * p[..., 1]
    wx, wy = cy * vx + sy * vy, -sy * vx + cy * vy

    def slab(pi, wi, hi):
        flat = jnp.abs(wi) < 1e-9
        w = jnp.where(flat, 1.0, wi)
        t1, t2 = (-hi - pi) / w, (hi - pi) / w
        inside = jnp.abs(pi) <= hi
        return (jnp.where(flat, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2)),
                jnp.where(flat, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2)))

    ax, bx = slab(px, wx, half[..., 0])
    ay, by = slab(py, wy, half[..., 1])
    box_in, box_out = jnp.maximum(ax, ay), jnp.minimum(bx, by)
    # upright cylinder (its circle in the plane) and ball (its sphere): t^2 + 2 b t + q = 0
    b = p[..., 0] * vx + p[..., 1] * vy
    r2 = half[..., 0] ** 2
    q_cyl = p[..., 0] ** 2 + p[..., 1] ** 2 - r2
    q = jnp.where(solids.kind[None] == SPHERE, q_cyl + p[..., 2] ** 2, q_cyl)
    disc = b * b - q
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    round_in = jnp.where(disc >= 0, -b - root, jnp.inf)
    round_out = jnp.where(disc >= 0, -b + root, -jnp.inf)
    is_box = solids.kind[None] == BOX
    t_in = jnp.where(is_box, box_in, round_in)
    t_out = jnp.where(is_box, box_out, round_out)
    level = (solids.kind[None] == SPHERE) | (jnp.abs(p[..., 2]) <= half[..., 2])
    hit = level & solids.valid[None] & (t_out >= t_in) & (t_out >= 0.0)
    return jnp.where(hit, jnp.where(t_in >= 0.0, t_in, t_out), jnp.inf)


def exposure(scene: Scene, geom: Geometry, cfg: Config) -> Array:
    """``[K, D]`` share of the five upwind shelter rays that meet nothing within ``wind.ray_length_m``.

    For wind blowing toward ``u_d`` the rays start at the object's centre, at +-``wind.ray_offset`` of its
    half-width across the wind and at +-``ray_offset`` of its half-height, and run upwind (``-u_d``); a ray
    is blocked by any solid (furniture or another object; ``scene.solids``, the primitives the grid is
    painted from) it meets within the reach, cast exactly as the reference's ``mj_ray`` (``ray_distance``):
    the grid's painting dilates every solid by up to a voxel, which sheltered objects beside others.
    """
    obj = scene.objects
    sol = scene.solids
    if sol is None:
        raise ValueError("exposure needs scene.solids (scene.device.build_scene / to_device keep them)")
    D = cfg.physics.n_directions
    u = directions(D, obj.com.dtype)
    reach = cfg.wind.ray_length_m
    a = cfg.wind.ray_offset
    K = obj.com.shape[0]

    def one(com, half_w, half_h, label):
        def per_dir(ud, hw):
            side = jnp.stack([-ud[1], ud[0], 0.0])
            up = jnp.stack([0.0, 0.0, half_h * a])
            o = com + jnp.stack([jnp.zeros(3), a * hw * side, -a * hw * side, up, -up])  # [5, 3]
            t = ray_distance(o, jnp.broadcast_to(-ud, (5, 2)), sol)  # [5, Q]
            blocked = jnp.any((t <= reach) & (sol.label[None] != label), axis=-1)
            return ordered_mean(1.0 - blocked.astype(com.dtype), 0)  # bits: engine.ordered

        return jax.vmap(per_dir)(u, half_w)

    return jax.vmap(one)(obj.com, 0.5 * geom.width, 0.5 * geom.height, jnp.arange(K))


def roll_survival(y: Array) -> Array:
    """``P(excursion in one sense > y)`` (``y`` in m) of a cylinder the reference wind toppled
    (``data/wind_roll.json``, ``scripts/derive_wind_roll.py``): its log interpolated linearly in ``y`` and,
    past the table, extrapolated along its last (exponential) slope; held at ``y <= 0``."""
    d = _load(str(ROLL))
    ys, p = np.asarray(d["roll_y"]), np.asarray(d["roll"])
    logp = np.log(p)
    slope = (logp[-1] - logp[-2]) / (ys[-1] - ys[-2])
    yc = jnp.maximum(y, 0.0)
    inside = jnp.interp(yc, jnp.asarray(ys, y.dtype), jnp.asarray(logp, y.dtype))
    beyond = logp[-1] + slope * (yc - ys[-1])
    return jnp.exp(jnp.where(yc > ys[-1], beyond, inside))


def lying_roll_off(geom: Geometry) -> Array:
    """``[K, D]``: the wind's ``Load.agitation``: the probability that a cylinder toppled toward ``u_d``
    rolls off one of its open rolling sides (``+-90 deg``, no wall, not the floor), over the share of open
    sides ``Release.roll_off`` already counts (their product is that probability).

    Lying on its side with its axis about along the wind, it rolls freely (no rolling friction in the
    reference) and drifts across the wind for the rest of the trial; it leaves toward a side with the
    probability that the excursion in that sense beats that side's edge distance (``roll_survival``,
    measured on the validator), the two sides' shares adding up. The roll starts where it lies: its centre
    ``d + h`` along ``u_d`` from where it stood (no farther than the support's edge or wall that way), so the
    edge distance is measured from there, across ``u_d``, to the support's outline (the polygon through the
    ``D`` points ``s_exit u_k``; an edge is open where neither end is a wall): a bottle toppled away from an
    edge beside it rolls away from that edge too. The earthquake's counterpart is ``fields.lying_roll_off``.
    """
    s, wall = geom.s_exit, geom.wall
    D = s.shape[1]
    dt = s.dtype
    u = directions(D, dt)  # [D, 2]
    bounded = s < 0.5 * FAR
    open_ = (1.0 - wall.astype(dt)) * bounded  # [K, D]
    b = jnp.where(bounded, s, 0.0)[..., None] * u  # [K, D, 2] outline points
    e = jnp.roll(b, -1, axis=1) - b  # [K, D, 2] outline edges k -> k + 1
    edge_open = open_ * jnp.roll(open_, -1, axis=1)  # [K, D]
    lie = jnp.minimum(geom.d_tip + geom.h[:, None], jnp.where(bounded, s, 0.0))  # [K, D] its centre lying
    p0 = lie[..., None] * u  # [K, D, 2]

    def cross(a, c):
        return a[..., 0] * c[..., 1] - a[..., 1] * c[..., 0]

    def side(v):  # v [D, 2]: the rolling direction for each toppling direction
        rel = b[:, None, :, :] - p0[:, :, None, :]  # [K, D(topple), D(edge), 2]
        ee = e[:, None, :, :]
        vv = v[None, :, None, :]
        den = cross(vv, ee)
        ok = jnp.abs(den) > 1e-12
        den = jnp.where(ok, den, 1.0)
        t = cross(rel, ee) / den
        w = cross(rel, vv) / den
        # past 0.1 mm: a cylinder lying against a wall starts on the outline, whose own edge there must not
        # count (t ~ 0 either side of 0 by rounding, jitted or not); a ray through a vertex meets both edges
        hit = ok & (t > 1e-4) & (w >= -1e-6) & (w <= 1.0 + 1e-6) & (jnp.sum(ee * ee, -1) > 0.0)
        t = jnp.where(hit, t, jnp.inf)
        k = jnp.argmin(t, axis=-1)  # [K, D] the edge it meets first
        t_hit = jnp.take_along_axis(t, k[..., None], -1)[..., 0]
        is_open = jnp.take_along_axis(jnp.broadcast_to(edge_open[:, None, :], t.shape), k[..., None],
                                      -1)[..., 0] * jnp.isfinite(t_hit)
        return is_open * roll_survival(jnp.where(is_open > 0, t_hit, 0.0))  # [K, D]

    p = side(jnp.roll(u, -(D // 4), axis=0)) + side(jnp.roll(u, D // 4, axis=0))  # toward u_{d +- D/4}
    return per_open_side(p, open_)


def wind_load(scene: Scene, geom: Geometry, params: Params, cfg: Config) -> tuple[Array, Array, Array]:
    """``(weight, w_slide, w_tip)`` ``[K, D, 2 S]``: the first ``S`` gust samples in the sliding mode, the
    last ``S`` in the tipping mode (module docstring)."""
    w = cfg.wind
    g = cfg.physics.gravity
    dtype = geom.mass.dtype
    tab = tables_for(cfg)
    S = w.n_speed
    dirw = jnp.asarray(direction_weights(cfg.physics.n_directions, w.direction_deg, w.jitter_deg), dtype)
    expo = jax.lax.stop_gradient(exposure(scene, geom, cfg))  # [K, D]
    drag = 0.5 * w.air_density * scene.objects.cd[:, None] * geom.area * expo  # N per (m/s)^2
    f_mean = drag * params.wind_speed ** 2  # [K, D] at the mean speed
    m = geom.mass[:, None]
    mg = m * g
    h = geom.h[:, None]
    d = geom.d_tip
    b = barriers(geom, g)
    ball = geom.ball[:, None]

    # tipping: the gust's effective peak for a rocking block of rate p (I_O = I + m (d^2 + h^2))
    rho2 = (geom.inertia[:, None] + m * (d * d + h * h)) / m
    log_rate = 0.5 * jnp.log(g * h / rho2)
    peak = _interp_c1(log_rate, _c1_table(np.log(tab["tip_rate"]), tab["tip"], 57))  # [K, D, S]
    tip_ratio = (f_mean * h / (mg * d))[..., None] * peak ** 2
    w_tip = jnp.where(ball[..., None], 0.0, tip_ratio * b.tip[..., None])

    # sliding: travel A Psi(c) of a Coulomb block (a ball: 5/7 of it against c_rr), worth mu m g per metre
    mu = geom.friction[:, None]
    acc = f_mean / m  # A
    c = safe_sqrt(mu * g / jnp.maximum(acc, 1e-12))  # (frictionless: c = 0 with a finite gradient)
    psi = _interp_c1(c, _c1_table(tab["slide_c"], tab["slide"]))  # [K, D, S]; 0 past the last c
    travel = (geom.mobility[:, None] * acc)[..., None] * psi
    w_slide = (mu * mg)[..., None] * travel

    # which comes first: sliding (mu m g) or tipping (m g d / h); a ball only rolls
    # (the risk indicator's ratio form: sigma(log(F_tip / F_slide) / tau))
    gate = jax.nn.sigmoid((jnp.log(d) - jnp.log(jnp.maximum(mu * h, 1e-30))) / wind_tau(params, cfg))
    slides = jnp.where(ball, 1.0, gate)  # [K, D]
    zeros = jnp.zeros_like(w_tip)
    base = dirw[None, :] / S
    weight = jnp.concatenate([jnp.broadcast_to((base * slides)[..., None], w_tip.shape),
                              jnp.broadcast_to((base * (1.0 - slides))[..., None], w_tip.shape)], axis=-1)
    return weight, jnp.concatenate([w_slide, zeros], -1), jnp.concatenate([zeros, w_tip], -1)

"""Disturbance fields (the seed's section III): what pushes each object, how often, how hard.

A field is a pure function ``field(scene, geom, params, cfg) -> Load``.  ``Load`` holds, for every object,
a discrete distribution over (push direction ``u_d``, intensity sample ``s``): its probability ``weight`` and
the work available against each barrier (sliding, tipping) in joules.  The risk stage (``risk.py``) turns a
``Load`` into ``p_fall`` / ``risk_J`` without knowing which field made it, so new fields (the human field)
plug in by registering a function in ``FIELDS``.

* ``earthquake``: horizontal ground shaking through the contact surface; per quake a ground frequency
  f_g ~ U[lo, hi], pulses at ``f = pulse_freq_ratio x f_g`` and ``N = 2 f T_strong`` half-cycle pulses whose
  amplitudes follow the Rayleigh law of a narrow-band Gaussian process scaled so the largest is the peak of
  the shaking along one direction (``component_peak_share x pga``: pga is the peak of the horizontal
  magnitude).  Each pulse pumps ``1/2 m dv^2`` into sliding (``dv = integral (a - mu g)^+``) and, into
  rocking about the pivot edge, the energy of Housner's rocking block at the end of the pulse
  (``physics.rocking_pulse_ratio``); pulses of random phase add their energies. A toppled cylinder rolls
  off only toward an edge the rest of the quake carries it to (``lying_roll_off``, the Load's agitation).
  A ball rolls (``physics``): in its support's frame it moves as ``mobility``
  (5/7) x a sliding block whose friction is the rolling resistance (Newmark's block; the validator's MuJoCo
  ball follows it within 4 %, tests/test_sim.py). Its energy is the same pulse sum at ``mobility`` with
  ``c_rr g`` as the threshold, but no more than what rolling ``mobility x`` the block's displacement takes: a
  share (``NEWMARK_SHARE``, measured on the validator's records) of the peak ground displacement
  (``pga x earthquake.pgd_per_pga_s2``) that falls as the rolling resistance grows against the quake.
* ``wind``: the reference wind (``engine.wind``): drag on the area the five upwind shelter rays leave
  exposed; a block tips (at the gust's effective peak for its rocking rate) or slides (as a Coulomb block
  under the reference gusts), whichever its force thresholds put first; tables derived from the validator's
  gust process (``data/gust_tables.json``).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fallrisk_jax.config import Config
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import (
    Geometry,
    barriers,
    pulse_excess_velocity,
    rocking_pulse_ratio,
    safe_sqrt,
)
from fallrisk_jax.engine.wind import (  # noqa: F401 (direction_weights, exposure: re-exported)
    direction_weights,
    exposure,
    gust_peak_factors,
    wind_load,
    wind_tau,
)
from fallrisk_jax.scene.device import FAR, Scene

Array = jax.Array


class Load(NamedTuple):
    """Disturbance samples at each object, ``[K, D, S]`` (object, push direction, intensity sample).

    weight:  probability of the sample (sums to 1 over D, S for a per-event field; the human field documents
             its own rate).
    w_slide: work available against the sliding barrier (J).
    w_tip:   work available against the tipping barrier toward ``u_d`` (J).
    agitation: [], [K] or [K, D]: does the disturbance go on shaking an object after it toppled toward u_d
             far enough to roll it off (the earthquake: ``lying_roll_off``; 0: a gust along the axis of a
             fallen bottle, a single blow)? A toppled cylinder that is still shaken rolls off its support
             unless walls stop it.
    common:  are the samples scene-wide events (sample ``(d, s)`` is the same quake or gust at every object,
             with the same weight)? Then an object resting on another falls with it in the very sample that
             drops its support (``risk.carry``); otherwise (the human field's per-object hits) the two falls
             combine as independent events.
    """

    weight: Array
    w_slide: Array
    w_tip: Array
    agitation: Array | float = 0.0
    common: bool = False


# ------------------------------------------------------------------------------------------------ earthquake
def _quantile_midpoints(n: int) -> np.ndarray:
    return (np.arange(n) + 0.5) / n


# Displacement of a Newmark sliding block (yield acceleration r x pga) over the validator's quake records
# (validate.quake.quake_accel: 600 records and the 1.5 s after them), median, as a share of pga x
# pgd_per_pga_s2 (0.0427 s^2): at r -> 0 the block stays put while the ground moves (and drifts on after it);
# tests/test_sim.py re-measures it
NEWMARK_R = (0.005, 0.01, 0.02, 0.035, 0.05, 0.1, 0.2, 0.4)
CYLINDER_MOBILITY = 2.0 / 3.0  # m / (m + I / r^2), I = 1/2 m r^2: a solid cylinder rolling on its side
NEWMARK_SHARE = (0.8939, 0.6324, 0.4700, 0.3643, 0.3153, 0.2207, 0.1452, 0.0575)


def newmark_share(r: Array) -> Array:
    """Interpolated ``NEWMARK_SHARE`` at yield ratios ``r`` (linear in log r, held at the ends)."""
    log_r = jnp.log(jnp.clip(r, NEWMARK_R[0], NEWMARK_R[-1]))
    return jnp.interp(log_r, jnp.log(jnp.asarray(NEWMARK_R, log_r.dtype)),
                      jnp.asarray(NEWMARK_SHARE, log_r.dtype))


STRONG_MOTION_MAX_S = 2.6  # the upper bound of Params.strong_motion_s (params.BOUNDS): the static pulse slots


def pulse_amplitudes(freqs: Array, strong_s: Array, freq_hi_hz: float) -> tuple[Array, Array]:
    """``(amp, count)`` ``[F, N]``: the half-cycle pulses of a quake of dominant frequency ``f`` and
    strong-motion duration ``T``, largest first: ``n = 2 f T`` of them (continuous in ``T``: the last one
    counts by its fraction, ``count = clip(n - k + 1, 0, 1)`` for the ``k``-th), amplitudes the Rayleigh
    quantiles ``sqrt(2 ln(n / (k - 1/2)))`` of a narrow-band Gaussian process's peaks, over the largest's
    ``sqrt(2 ln 2n)`` so that it is the peak ground acceleration. At an integer ``n`` these are the ``n``
    quantile midpoints ``(i + 1/2) / n`` of the Rayleigh law. ``N`` is static: ``2 f_hi x 2.6 s``."""
    n_max = int(np.ceil(2 * freq_hi_hz * STRONG_MOTION_MAX_S))
    n = jnp.maximum(2.0 * freqs * strong_s, 1.0)[:, None]  # [F, 1]
    k = jnp.arange(1, n_max + 1, dtype=freqs.dtype)[None, :]
    count = jnp.clip(n - k + 1.0, 0.0, 1.0)
    r = safe_sqrt(2.0 * jnp.log(n / jnp.minimum(k - 0.5, n)))
    return r / jnp.sqrt(2.0 * jnp.log(2.0 * n)), count


def earthquake(scene: Scene, geom: Geometry, params: Params, cfg: Config) -> Load:
    q = cfg.earthquake
    g = cfg.physics.gravity
    D = cfg.physics.n_directions
    dtype = geom.mass.dtype
    f_np = q.freq_lo_hz + (q.freq_hi_hz - q.freq_lo_hz) * _quantile_midpoints(q.n_freq)
    freqs = jnp.asarray(f_np, dtype) * params.pulse_freq_ratio  # the pulses' frequency at each f_g sample
    # the pulses act along u_d: the shaking's component there peaks at a share of the magnitude's peak (pga)
    a_peak = params.pga_g * g * q.component_peak_share
    # [F, N]: the pulses' shares of the peak and how much each counts
    amp, count = pulse_amplitudes(freqs, params.strong_motion_s, q.freq_hi_hz)
    half_period = 0.5 / freqs  # [F]
    a = a_peak * amp  # [F, N]

    mu_g = (geom.friction * g)[:, None, None, None]  # [K,1,1,1]
    dv_slide = pulse_excess_velocity(a[None, None], mu_g, half_period[None, None, :, None])  # [K,1,F,N]
    # a ball rolls (threshold c_rr g) and keeps only ``mobility`` of that energy in its COM's motion
    w_slide = 0.5 * (geom.mass * geom.mobility)[:, None, None] * jnp.sum(count * dv_slide ** 2, axis=-1)
    # ... and, barely resisted, it stays put while the ground moves under it: it rolls ``mobility`` x the
    # displacement of a Newmark block with yield c_rr g, a share of the peak ground displacement that falls
    # with r = c_rr g / pga (work c_rr m g x against the barrier c_rr m g s)
    pgd = params.pga_g * g * q.pgd_per_pga_s2
    share = newmark_share(geom.friction / params.pga_g)  # r = c_rr g / (pga g)
    roll_cap = (geom.friction * geom.mass * g * geom.mobility * share * pgd)[:, None, None]
    w_slide = jnp.where(geom.ball[:, None, None], jnp.minimum(w_slide, roll_cap), w_slide)
    w_slide = jnp.broadcast_to(w_slide, (geom.mass.shape[0], D, q.n_freq))

    h = geom.h[:, None]
    i_pivot = geom.inertia[:, None] + geom.mass[:, None] * (geom.d_tip ** 2 + h * h)  # [K, D]
    rho2 = (i_pivot / geom.mass[:, None])[:, :, None, None]  # I_O / m
    ratio = rocking_pulse_ratio(a[None, None], geom.d_tip[:, :, None, None], h[:, :, None, None],
                                half_period[None, None, :, None], rho2, g)  # [K, D, F, N]
    w_tip = barriers(geom, g).tip[..., None] * jnp.sum(count * ratio, axis=-1)
    weight = jnp.full(w_tip.shape, 1.0 / (D * q.n_freq), dtype)
    return Load(weight, w_slide, w_tip, lying_roll_off(geom, params, cfg), common=True)


def lying_roll_off(geom: Geometry, params: Params, cfg: Config) -> Array:
    """``[K, D]``: the earthquake's ``agitation`` of a cylinder toppled toward ``u_d``, the share of its open
    rolling sides (``+-90 deg``, no wall, not the floor) toward which the rest of the quake rolls it off.

    Lying on its side it is a rolling body (mobility ``m / (m + I / r^2) = 2/3`` for a solid cylinder,
    resistance ``c_rr``) that, like the ball, stays put while its support moves under it: it rolls ``2/3`` of
    a Newmark block's displacement (``newmark_share(c_rr / pga) x pgd``), of which only the share left after
    it toppled (``earthquake.roll_after_share``; it topples on the strongest pulse, mid-record) carries it
    further.  It leaves toward a side when that distance beats the side's edge distance ``s_exit`` (compared
    as rolling work against the rolling barrier ``c_rr m g s``, with the risk indicator's ratio softness
    ``tau``).  Without this (agitation 1) every bottle that toppled on a large table rolled off it.
    """
    q, g = cfg.earthquake, cfg.physics.gravity
    D = geom.s_exit.shape[1]
    c_rr = cfg.physics.rolling_resistance
    pgd = params.pga_g * g * q.pgd_per_pga_s2
    x_roll = CYLINDER_MOBILITY * newmark_share(c_rr / params.pga_g) * pgd * q.roll_after_share
    open_ = (1.0 - geom.wall.astype(x_roll.dtype)) * (geom.s_exit < 0.5 * FAR)
    ind = jax.nn.sigmoid((jnp.log(jnp.maximum(x_roll, 1e-9)) - jnp.log(jnp.maximum(geom.s_exit, 1e-9)))
                         / params.tau)
    sides = [jnp.roll(x, shift, axis=1) for x in (open_, open_ * ind) for shift in (-(D // 4), D // 4)]
    n_open = sides[0] + sides[1]
    return jnp.where(n_open > 0, (sides[2] + sides[3]) / jnp.maximum(n_open, 1e-9), 0.0)


# ------------------------------------------------------------------------------------------------ wind
def wind(scene: Scene, geom: Geometry, params: Params, cfg: Config) -> Load:
    """The reference wind (``engine.wind``): each gust sample in the sliding and in the tipping mode."""
    weight, w_slide, w_tip = wind_load(scene, geom, params, cfg)
    return Load(weight, w_slide, w_tip, common=True)


FieldFn = Callable[[Scene, Geometry, Params, Config], Load]
FIELDS: dict[str, FieldFn] = {"earthquake": earthquake, "wind": wind}
# a field's risk-indicator softness when it is not ``params.tau`` (``pipeline.score``)
FIELD_TAU: dict[str, Callable[[Params, Config], Array]] = {"wind": wind_tau}


def field_tau(name: str, params: Params, cfg: Config) -> Array:
    """The indicator softness ``pipeline.score`` uses for field ``name``."""
    fn = FIELD_TAU.get(name)
    return params.tau if fn is None else fn(params, cfg)


def register_field(name: str, fn: FieldFn) -> None:
    """Plug a disturbance field into the pipeline (``--field name``)."""
    FIELDS[name] = fn


PLUGINS = {"human": "fallrisk_jax.human.field"}  # modules that register a field


def get_field(name: str) -> FieldFn:
    """The field function for ``name``, importing the module that registers it on first use."""
    if name not in FIELDS and name in PLUGINS:
        import importlib

        importlib.import_module(PLUGINS[name])
    if name not in FIELDS:
        raise KeyError(f"unknown field {name!r}; known: {sorted(set(FIELDS) | set(PLUGINS))}")
    return FIELDS[name]

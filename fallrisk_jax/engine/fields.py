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
  freely and leaves toward a side with the probability that the rest of the quake carries it that far
  (``lying_roll_off``, the Load's agitation: the distribution of that distance over the reference's records).
  A ball rolls (``physics``): in its support's frame it moves as ``mobility``
  (5/7) x a sliding block whose friction is the rolling resistance (Newmark's block; the validator's MuJoCo
  ball follows it within 4 %, tests/test_sim.py). Its energy is the same pulse sum at ``mobility`` with
  ``c_rr g`` as the threshold, but no more than what rolling ``mobility x`` the block's displacement takes: a
  share (``NEWMARK_SHARE``, measured on the validator's records) of the peak ground displacement
  (``pga x earthquake.pgd_per_pga_s2``) that falls as the rolling resistance grows against the quake.
* ``wind``: the reference wind (``engine.wind``): drag on the area the five upwind shelter rays leave
  exposed; a block tips (at the gust's effective peak for its rocking rate) or slides (as a Coulomb block
  under the reference gusts), whichever its force thresholds put first; tables derived from the validator's
  gust process (``data/gust_tables.json``). A toppled cylinder drifts across the wind on its side and can
  roll off an open side (the Load's agitation, ``data/wind_roll.json``).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fallrisk_jax.config import Config
from fallrisk_jax.engine.ordered import ordered_sum
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import (
    Geometry,
    barriers,
    per_open_side,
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
from fallrisk_jax.engine.wind import lying_roll_off as wind_roll_off
from fallrisk_jax.scene.device import FAR, Scene

Array = jax.Array


class Load(NamedTuple):
    """Disturbance samples at each object, ``[K, D, S]`` (object, push direction, intensity sample).

    weight:  probability of the sample (sums to 1 over D, S for a per-event field; the human field documents
             its own rate).
    w_slide: work available against the sliding barrier (J).
    w_tip:   work available against the tipping barrier toward ``u_d`` (J).
    agitation: [], [K] or [K, D]: does the disturbance go on shaking an object after it toppled toward u_d
             far enough to roll it off? Times ``Release.roll_off`` (the share of its rolling sides that are
             open) it is the probability that a toppled cylinder rolls off (the earthquake:
             ``lying_roll_off``, from the distribution of the rest of the quake's displacement; the wind:
             ``wind.lying_roll_off``, from the drift of the validator's toppled cylinders across the wind;
             0: a single blow; 1: it rolls off whichever side is open).
    common:  are the samples scene-wide events (sample ``(d, s)`` is the same quake or gust at every object,
             with the same weight)? Then an object resting on another falls with it in the very sample that
             drops its support (``risk.carry``); otherwise (the human field's per-object hits) the two falls
             combine as independent events.
    pivot_landing: does a toppled box land along its pivot side's normal (``Release.off_after_tip_pivot``:
             the earthquake, which has no lasting direction) rather than along u_d (the default)?
    """

    weight: Array
    w_slide: Array
    w_tip: Array
    agitation: Array | float = 0.0
    common: bool = False
    pivot_landing: bool = False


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
    w_slide = 0.5 * (geom.mass * geom.mobility)[:, None, None] * ordered_sum(count * dv_slide ** 2)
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
    w_tip = barriers(geom, g).tip[..., None] * ordered_sum(count * ratio)
    weight = jnp.full(w_tip.shape, 1.0 / (D * q.n_freq), dtype)
    return Load(weight, w_slide, w_tip, lying_roll_off(geom, params, cfg), common=True, pivot_landing=True)


# A toppled cylinder lying on its side rolls freely: the validator's (and the truth's) cylinders have no
# rolling friction (MuJoCo condim 3), and a free solid cylinder on a shaken support moves, relative to it,
# as ``CYLINDER_MOBILITY`` x the ground's displacement since the topple less the ground's velocity then times
# the time since: ``x(t) = -2/3 (u_g(t) - u_g(t0) - v_g(t0) (t - t0))`` (tests/test_sim.py checks MuJoCo's
# lying cylinder against it). It keeps the velocity it toppled with while the ground swings back, so after
# a topple mid-record it drifts far, mostly one way. ``ROLL_SURVIVAL[i][j]``: over the validator's records
# (600, with the 1.5 s watched after them, unit pga, a random rolling axis, both senses pooled), the share in
# which that free excursion in one sense, after a topple at ``ROLL_T0[i]`` s, beats ``ROLL_Y[j]`` x pga x
# pgd_per_pga_s2 (scripts/derive_quake_defaults.py; tests/test_sim.py re-measures it). The two senses almost
# never both go far (a record that rolls it 0.5 pgd both ways: under 0.5 %), so a side's share adds up.
QUAKE_RECORD_S = 3.0  # the reference quake's record (validate.quake.QUAKE["duration"])
ROLL_T0 = (0.4, 0.8, 1.2, 1.6, 2.0)
ROLL_Y = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
ROLL_SURVIVAL = (
    (0.6025, 0.5542, 0.5, 0.445, 0.4033, 0.355, 0.3008, 0.2208, 0.155, 0.0733, 0.0425, 0.0108, 0.0042, 0.0),
    (0.6075, 0.5467, 0.4892, 0.4292, 0.3917, 0.3142, 0.2692, 0.19, 0.1342, 0.0692, 0.0367, 0.0067, 0.0, 0.0),
    (0.5933, 0.545, 0.4833, 0.4158, 0.3708, 0.3142, 0.2642, 0.175, 0.1158, 0.05, 0.0258, 0.005, 0.0008, 0.0),
    (0.5808, 0.515, 0.4542, 0.3942, 0.3517, 0.29, 0.2358, 0.1417, 0.0842, 0.0325, 0.0133, 0.0025, 0.0, 0.0),
    (0.5042, 0.4708, 0.4325, 0.3692, 0.3133, 0.2342, 0.1717, 0.0817, 0.0392, 0.0058, 0.0033, 0.0, 0.0, 0.0),
)


def roll_survival(y: Array, t0: Array) -> Array:
    """``P(free excursion in one sense > y x pga x pgd)`` after a topple at ``t0`` s: ``ROLL_SURVIVAL``
    interpolated linearly in ``log y`` (held below the first, 0 past the last) and in ``t0`` (held at the
    ends)."""
    log_y = jnp.log(jnp.clip(y, ROLL_Y[0], ROLL_Y[-1]))
    grid = jnp.log(jnp.asarray(ROLL_Y, log_y.dtype))
    rows = jnp.stack([jnp.interp(log_y, grid, jnp.asarray(r, log_y.dtype)) for r in ROLL_SURVIVAL], -1)
    t = jnp.clip(t0, ROLL_T0[0], ROLL_T0[-1])
    w = jnp.maximum(1.0 - jnp.abs(t - jnp.asarray(ROLL_T0, log_y.dtype)) / (ROLL_T0[1] - ROLL_T0[0]), 0.0)
    return ordered_sum(rows * w, -1)


def lying_roll_off(geom: Geometry, params: Params, cfg: Config) -> Array:
    """``[K, D]``: the earthquake's ``agitation`` of a cylinder toppled toward ``u_d``: the probability that
    the rest of the quake rolls it off one of its open rolling sides (``+-90 deg``, no wall, not the floor),
    over the share of open sides ``Release.roll_off`` already counts (their product is that probability).

    Lying on its side it rolls freely (no rolling resistance in the reference) and, from the topple at
    ``t0 = (1 - roll_after_share) x 3 s`` (``Params.roll_after_share``: the share of the record still to
    come), moves ``2/3`` of the free excursion ``ROLL_SURVIVAL`` tabulates over the reference's records: it
    leaves toward a side with probability ``roll_survival(s_exit / (2/3 pga g pgd), t0)``, and the two
    sides' shares add (a record rolls it far one way only). The distribution, not its median: a median
    against the edge distance gave 0 to bottles the simulation rolls off a shelf 25-50 % of the time.
    """
    q, g = cfg.earthquake, cfg.physics.gravity
    D = geom.s_exit.shape[1]
    scale = CYLINDER_MOBILITY * params.pga_g * g * q.pgd_per_pga_s2  # metres per unit of ROLL_Y
    t0 = (1.0 - params.roll_after_share) * QUAKE_RECORD_S
    open_ = (1.0 - geom.wall.astype(scale.dtype)) * (geom.s_exit < 0.5 * FAR)
    p_side = open_ * roll_survival(geom.s_exit / scale, t0)
    return per_open_side(jnp.roll(p_side, -(D // 4), axis=1) + jnp.roll(p_side, D // 4, axis=1), open_)


# ------------------------------------------------------------------------------------------------ wind
def wind(scene: Scene, geom: Geometry, params: Params, cfg: Config) -> Load:
    """The reference wind (``engine.wind``): each gust sample in the sliding and in the tipping mode."""
    weight, w_slide, w_tip = wind_load(scene, geom, params, cfg)
    return Load(weight, w_slide, w_tip, wind_roll_off(geom), common=True)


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

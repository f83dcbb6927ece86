"""Risk (the seed's eq. 1-2): expected indicator of crossing an energy barrier x released energy.

For each object, push direction ``d`` and intensity sample ``s`` of a ``Load``:

* slide off:  ``I_s = ind(W_slide, B_slide)`` (zero through a wall);
* tip:        ``I_t = ind(W_tip, B_tip)``; a toppled object leaves its support with probability ``off``
              (it lands off it, or, while the disturbance goes on shaking it, a cylinder rolls off);
* leaves the support: ``1 - (1 - I_s)(1 - I_t off)``, releasing ``m g x drop``;
* topples in place: ``I_t (1 - off)(1 - I_s)``, releasing the smaller ``m g (h - d)^+``.

``p_fall = E[leaves]`` and ``risk_J = E[leaves x fall + topples x topple]`` over the Load's weights.

Stacks (``carry``): an object resting on another (``Objects.parent``) also leaves when its support does, and
falls with it; ``p_fall`` and ``risk_J`` include that, ``p_fall_own`` is the object's own share (its support
staying put).

The soft indicator ``ind`` has temperature ``tau`` (a Params leaf) and tends to the paper's hard indicator
``1[W >= B]`` as ``tau -> 0``: ``"difference"`` is the paper's ``sigma((W - B) / tau)`` with tau in joules;
``"ratio"`` (default) is ``sigma(log(W / B) / tau)``, the same limit, but scale-free, so one tau serves a
20 g die and a 5 kg vase.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from fallrisk_jax.engine.fields import Load
from fallrisk_jax.engine.ordered import ordered_mean, ordered_sum
from fallrisk_jax.engine.physics import Barriers, Geometry, Release

Array = jax.Array
TINY = 1e-30


class FieldRisk(NamedTuple):
    p_fall: Array  # [K] expected indicator of leaving the support
    risk_J: Array  # [K] expected released energy (J): the paper's risk
    p_topple: Array  # [K] expected indicator of toppling without leaving
    mass_kg: Array  # [K] the mass the engine used (``physics.object_mass``), for the report
    p_fall_own: Array  # [K] expected indicator of leaving its support on its own (p_fall less the stack)


def soft_indicator(work: Array, barrier: Array, tau: Array, mode: str = "ratio") -> Array:
    """Smooth ``1[work >= barrier]``; ``tau -> 0`` gives the hard indicator (0.5 exactly at equality)."""
    if mode == "difference":
        return jax.nn.sigmoid((work - barrier) / tau)
    w = jnp.maximum(work, TINY)
    b = jnp.maximum(barrier, TINY)
    return jax.nn.sigmoid((jnp.log(w) - jnp.log(b)) / tau)


def carry(parent: Array, leaves: Array, energy: Array, topples: Array, land: Array, rest_top: Array,
          mass_g: Array, max_depth: int) -> tuple[Array, Array, Array]:
    """Falls carried up a stack: ``(leaves, energy, topples)`` of each object with what it rests on.

    ``parent [K]``: the object each rests on (< 0: furniture or the floor). ``leaves``, ``energy``,
    ``topples`` ``[K, ...]``: its own indicator of leaving its support, released energy (J) and indicator of
    toppling in place; ``land [K, ...]``: the height of the surface it lands on when it leaves on its own;
    ``rest_top [K]``: its COM height less the height its COM rests at above a landing surface
    (``z_com - rest_h``); ``mass_g [K]``: its weight (N). The trailing axes are the disturbance samples
    (``[K, D, S]``, a field whose samples are scene-wide events) or none (``[K]``, per-object expectations).

    With ``q`` the support's total indicator of leaving (its own, or carried by what it rests on, and so on
    down the stack) and ``L_p`` where the support lands then:

    * ``leaves_total = 1 - (1 - leaves) (1 - q)``: it goes when its support goes, and can go on its own;
    * ``energy_total = q x m g (z_com - rest_h - L_p)^+ + (1 - q) x energy``: carried, it falls from its own
      height to where its support lands (the support's drop plus its height above the support); left in place,
      its own release;
    * ``topples_total = (1 - q) topples``; and the landing height of a leaving object is the mix
      ``(q L_p + (1 - q) leaves land) / leaves_total`` (what rests on it lands there too).

    Independence: ``1 - (1 - a)(1 - b)`` treats the two ways to leave as independent *within a sample*. For
    the earthquake and wind the samples are shared events (the same quake direction and frequency, the same
    gust), so the correlation through the field is kept: the very sample that drops the book carries the cup,
    and only the residual, soft-indicator uncertainty is combined independently (in the hard limit ``tau ->
    0`` the indicators are 0 or 1 and the formula is the exact "or"). For per-object samples (the human
    field's separate hits) the caller passes expectations and the events are independent hits.

    Propagation is ``min(max_depth, K) - 1`` Jacobi sweeps (static, so it jits and differentiates): exact for
    stacks of up to ``max_depth`` objects (``scene.device.stack_parents`` refuses deeper ones).
    """
    K = leaves.shape[0]
    has = (parent >= 0).reshape((K,) + (1,) * (leaves.ndim - 1))
    idx = jnp.where(parent >= 0, parent, 0)
    rest_top = rest_top.reshape(has.shape)
    mass_g = mass_g.reshape(has.shape)

    def sweep(_, state):
        tot, land_tot = state
        q = jnp.where(has, tot[idx], 0.0)
        new = 1.0 - (1.0 - leaves) * (1.0 - q)
        mix = q * land_tot[idx] + (1.0 - q) * leaves * land
        ok = new > 1e-12
        return new, jnp.where(ok, mix / jnp.where(ok, new, 1.0), land)

    tot, land_tot = jax.lax.fori_loop(0, max(min(max_depth, K) - 1, 0), sweep, (leaves, land))
    q = jnp.where(has, tot[idx], 0.0)
    e_carried = mass_g * jnp.maximum(rest_top - land_tot[idx], 0.0)
    return tot, q * e_carried + (1.0 - q) * energy, (1.0 - q) * topples


def evaluate(load: Load, bar: Barriers, rel: Release, geom: Geometry, tau: Array, mode: str = "ratio",
             valid: Array | None = None, parent: Array | None = None, gravity: float = 9.81,
             max_depth: int = 8) -> FieldRisk:
    """``Load [K, D, S]`` against ``Barriers``/``Release`` ``[K, D]`` -> ``FieldRisk [K]``.

    ``geom`` gives the walls (no sliding through them) and the masses (reported as ``mass_kg``); with
    ``parent`` (``Objects.parent``) falls are carried up stacks (``carry``: per sample when ``load.common``,
    else on the expectations), which also reads ``geom``'s ``z_com``, ``rest_h`` and ``drop_z``."""
    i_s = soft_indicator(load.w_slide, bar.slide[..., None], tau, mode)
    i_s = i_s * (1.0 - geom.wall.astype(i_s.dtype))[..., None]
    i_t = soft_indicator(load.w_tip, bar.tip[..., None], tau, mode)
    agitation = jnp.asarray(load.agitation)
    agitation = agitation[:, None] if agitation.ndim == 1 else agitation
    off_tip, pivot = rel.off_after_tip, load.pivot_landing
    if rel.off_after_tip_pivot is not None:  # the field's landing (a traced flag, as ``common``: selected)
        off_tip = (rel.off_after_tip_pivot if pivot else off_tip) if isinstance(pivot, bool) \
            else jnp.where(pivot, rel.off_after_tip_pivot, off_tip)
    off = (1.0 - (1.0 - off_tip) * (1.0 - agitation * rel.roll_off))[..., None]
    leaves = 1.0 - (1.0 - i_s) * (1.0 - i_t * off)
    topples = i_t * (1.0 - off) * (1.0 - i_s)
    energy = leaves * rel.fall[..., None] + topples * rel.topple[..., None]
    w = load.weight
    # expectations over (D, S) in a fixed order: the same bits alone and in a batch (``engine.ordered``)
    E = lambda x: ordered_sum(w * x, (1, 2))  # noqa: E731
    own = E(leaves)
    if parent is None:
        out = FieldRisk(own, E(energy), E(topples), geom.mass, own)
    else:
        land = jnp.broadcast_to(geom.drop_z[..., None], leaves.shape)
        args = (geom.z_com - geom.rest_h, geom.mass * gravity, max_depth)

        def per_sample():
            return tuple(E(x) for x in carry(parent, leaves, energy, topples, land, *args))

        def on_expectations():
            ok = own > 1e-12
            land_own = jnp.where(ok, E(leaves * land) / jnp.where(ok, own, 1.0), ordered_mean(geom.drop_z, 1))
            return carry(parent, own, E(energy), E(topples), land_own, *args)

        common = load.common
        if isinstance(common, bool):
            p, r, t = per_sample() if common else on_expectations()
        else:  # a traced flag: both, selected
            p, r, t = (jnp.where(common, a, b) for a, b in zip(per_sample(), on_expectations(), strict=True))
        out = FieldRisk(p, r, t, geom.mass, own)
    if valid is not None:
        out = FieldRisk(*(jnp.where(valid, x, 0.0) for x in out))
    return out

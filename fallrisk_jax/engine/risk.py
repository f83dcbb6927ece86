"""Risk (the seed's eq. 1-2): expected indicator of crossing an energy barrier x released energy.

For each object, push direction ``d`` and intensity sample ``s`` of a ``Load``:

* slide off:  ``I_s = ind(W_slide, B_slide)`` (zero through a wall);
* tip:        ``I_t = ind(W_tip, B_tip)``; a toppled object leaves its support with probability ``off``
              (it lands off it, or, while the disturbance goes on shaking it, a cylinder rolls off);
* leaves the support: ``1 - (1 - I_s)(1 - I_t off)``, releasing ``m g x drop``;
* topples in place: ``I_t (1 - off)(1 - I_s)``, releasing the smaller ``m g (h - d)^+``.

``p_fall = E[leaves]`` and ``risk_J = E[leaves x fall + topples x topple]`` over the Load's weights.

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
from fallrisk_jax.engine.physics import Barriers, Geometry, Release

Array = jax.Array
TINY = 1e-30


class FieldRisk(NamedTuple):
    p_fall: Array  # [K] expected indicator of leaving the support
    risk_J: Array  # [K] expected released energy (J): the paper's risk
    p_topple: Array  # [K] expected indicator of toppling without leaving
    mass_kg: Array  # [K] the mass the engine used (``physics.object_mass``), for the report


def soft_indicator(work: Array, barrier: Array, tau: Array, mode: str = "ratio") -> Array:
    """Smooth ``1[work >= barrier]``; ``tau -> 0`` gives the hard indicator (0.5 exactly at equality)."""
    if mode == "difference":
        return jax.nn.sigmoid((work - barrier) / tau)
    w = jnp.maximum(work, TINY)
    b = jnp.maximum(barrier, TINY)
    return jax.nn.sigmoid((jnp.log(w) - jnp.log(b)) / tau)


def evaluate(load: Load, bar: Barriers, rel: Release, geom: Geometry, tau: Array, mode: str = "ratio",
             valid: Array | None = None) -> FieldRisk:
    """``Load [K, D, S]`` against ``Barriers``/``Release`` ``[K, D]`` -> ``FieldRisk [K]``.

    ``geom`` gives the walls (no sliding through them) and the masses (reported as ``mass_kg``)."""
    i_s = soft_indicator(load.w_slide, bar.slide[..., None], tau, mode)
    i_s = i_s * (1.0 - geom.wall.astype(i_s.dtype))[..., None]
    i_t = soft_indicator(load.w_tip, bar.tip[..., None], tau, mode)
    agitation = jnp.asarray(load.agitation)
    agitation = agitation[:, None] if agitation.ndim == 1 else agitation
    off = (1.0 - (1.0 - rel.off_after_tip) * (1.0 - agitation * rel.roll_off))[..., None]
    leaves = 1.0 - (1.0 - i_s) * (1.0 - i_t * off)
    topples = i_t * (1.0 - off) * (1.0 - i_s)
    energy = leaves * rel.fall[..., None] + topples * rel.topple[..., None]
    w = load.weight
    out = FieldRisk(jnp.sum(w * leaves, axis=(1, 2)), jnp.sum(w * energy, axis=(1, 2)),
                    jnp.sum(w * topples, axis=(1, 2)), geom.mass)
    if valid is not None:
        out = FieldRisk(*(jnp.where(valid, x, 0.0) for x in out))
    return out

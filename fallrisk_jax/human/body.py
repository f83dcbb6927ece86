"""Secondary motion: body-part kernels (hands, feet) with defaults derived from real motion capture.

The defaults are read at import from ``fallrisk_jax/data/body_defaults.json``, written by
``scripts/derive_body_defaults.py`` from the shared walking trials (TRC, C3D, two CMU trials).
All fields are float32 arrays (numpy constants by default, safe to build while tracing), so a kernel is a
pytree that can be differentiated / fitted.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["BodyKernel", "BodyModel", "default_body_model", "N_SWING_BINS"]

N_SWING_BINS = 8
_DEFAULTS = Path(__file__).resolve().parents[1] / "data" / "body_defaults.json"


class BodyKernel(NamedTuple):
    """One body part (both sides pooled).

    lateral_offset: m, mean distance of the part from the walking line (left and right).
    height_lo, height_hi: m above the floor, 5th / 95th percentile while walking.
    speed_bins: [B] m/s, bin centres; speed_weights: [B] share of walking time (sums to 1).
    swing_bins: [8] rad, direction of the part's horizontal velocity relative to the walking direction
        (0 = forward, counter-clockwise = toward the walker's left); swing_weights: [8] share (sums to 1).
    mass: kg, segment mass (de Leva 1996 fractions x mean adult mass): the lower bound of the effective mass.
    effective_mass: kg, initial effective impact mass (segment + the next segment up); a parameter to fit.
    """

    lateral_offset: jnp.ndarray
    height_lo: jnp.ndarray
    height_hi: jnp.ndarray
    speed_bins: jnp.ndarray
    speed_weights: jnp.ndarray
    swing_bins: jnp.ndarray
    swing_weights: jnp.ndarray
    mass: jnp.ndarray
    effective_mass: jnp.ndarray


class BodyModel(NamedTuple):
    walking_speed: jnp.ndarray      # m/s
    hand: BodyKernel
    foot: BodyKernel


def _kernel(d) -> BodyKernel:
    e = np.asarray(d["speed_edges"], np.float32)
    w = np.asarray(d["speed_weights"], np.float32)
    sw = np.asarray(d["swing_weights"], np.float32)
    # numpy, not jnp: a kernel may be built while a function is being traced, and must not hold tracers
    f = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return BodyKernel(f(d["lateral_offset"]), f(d["height_band"][0]), f(d["height_band"][1]),
                      f(0.5 * (e[:-1] + e[1:])), f(w / w.sum()),
                      f(np.arange(N_SWING_BINS) * 2 * np.pi / N_SWING_BINS), f(sw / sw.sum()),
                      f(d["mass"]), f(d["effective_mass"]))


def default_body_model(path=None) -> BodyModel:
    d = json.loads(Path(path or _DEFAULTS).read_text())
    return BodyModel(np.asarray(d["walking_speed"], np.float32), _kernel(d["hand"]), _kernel(d["foot"]))


DEFAULT = default_body_model()

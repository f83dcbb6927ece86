"""``Params``: the one pytree of differentiable model parameters, kept unconstrained.

Every leaf is a float scalar in an unconstrained space (log, or logit for the restitution in [0, 1]); the
properties give the physical value.  ``init_params(cfg)`` builds the starting point from the config (material
defaults, quake strength, wind speed, ...); ``to_physical`` / ``from_physical`` convert to and from a plain dict
(params.json, risk.json).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from fallrisk_jax.config import Config
from fallrisk_jax.errors import InputError

Array = jax.Array


def _logit(p: float) -> float:
    p = min(max(p, 1e-6), 1 - 1e-6)
    return math.log(p / (1 - p))


class Params(NamedTuple):
    """Unconstrained model parameters (all scalars).

    log_mass_scale:      log of a factor on every object's mass (1 = masses as resolved from the scene).
    log_friction_scale:  log of a factor on every object's friction coefficient.
    logit_restitution:   logit of e in [0, 1] for limb impacts (e = 1: the paper's elastic collision).
    log_hand_mass:       log effective hand mass, kg (a limb carried by a walking body).
    log_foot_mass:       log effective foot mass, kg.
    log_motion_scale:    log of a factor on limb speeds.
    log_tau:             log softness of the risk indicator (see ``risk.indicator``).
    log_path_temperature: log temperature of the soft shortest paths (units of one step's cost).
    log_pga_g:           log peak ground acceleration of the earthquake field, in g.
    log_wind_speed:      log mean wind speed, m/s.
    log_speed_noise:     log of the s.d. of the log of a seen speed (an observer's noisy perception of how fast
                         something moves; the Physion push field's intuitive-physics expectation).
    log_position_noise:  log s.d. (m) of a seen horizontal offset (where a centre of mass sits relative to an
                         edge; the same expectation).
    """

    log_mass_scale: Array
    log_friction_scale: Array
    logit_restitution: Array
    log_hand_mass: Array
    log_foot_mass: Array
    log_motion_scale: Array
    log_tau: Array
    log_path_temperature: Array
    log_pga_g: Array
    log_wind_speed: Array
    log_speed_noise: Array
    log_position_noise: Array

    @property
    def mass_scale(self):
        return jnp.exp(self.log_mass_scale)

    @property
    def friction_scale(self):
        return jnp.exp(self.log_friction_scale)

    @property
    def restitution(self):
        return jax.nn.sigmoid(self.logit_restitution)

    @property
    def hand_mass(self):
        return jnp.exp(self.log_hand_mass)

    @property
    def foot_mass(self):
        return jnp.exp(self.log_foot_mass)

    @property
    def motion_scale(self):
        return jnp.exp(self.log_motion_scale)

    @property
    def tau(self):
        return jnp.exp(self.log_tau)

    @property
    def path_temperature(self):
        return jnp.exp(self.log_path_temperature)

    @property
    def pga_g(self):
        return jnp.exp(self.log_pga_g)

    @property
    def wind_speed(self):
        return jnp.exp(self.log_wind_speed)

    @property
    def speed_noise(self):
        return jnp.exp(self.log_speed_noise)

    @property
    def position_noise(self):
        return jnp.exp(self.log_position_noise)


# physical name -> (leaf, to unconstrained, from unconstrained)
PHYSICAL = {
    "mass_scale": ("log_mass_scale", math.log, math.exp),
    "friction_scale": ("log_friction_scale", math.log, math.exp),
    "restitution": ("logit_restitution", _logit, lambda x: 1 / (1 + math.exp(-x))),
    "hand_mass_kg": ("log_hand_mass", math.log, math.exp),
    "foot_mass_kg": ("log_foot_mass", math.log, math.exp),
    "motion_scale": ("log_motion_scale", math.log, math.exp),
    "tau": ("log_tau", math.log, math.exp),
    "path_temperature": ("log_path_temperature", math.log, math.exp),
    "pga_g": ("log_pga_g", math.log, math.exp),
    "wind_speed_ms": ("log_wind_speed", math.log, math.exp),
    "speed_noise": ("log_speed_noise", math.log, math.exp),
    "position_noise_m": ("log_position_noise", math.log, math.exp),
}
# bounds on the physical values (fitting clips to these; params.json outside them is refused)
BOUNDS = {
    "mass_scale": (0.05, 20.0),
    "friction_scale": (0.1, 5.0),
    "restitution": (0.0, 1.0),
    "hand_mass_kg": (0.3, 20.0),
    "foot_mass_kg": (0.5, 40.0),
    "motion_scale": (0.1, 10.0),
    "tau": (1e-3, 10.0),
    "path_temperature": (1e-3, 0.5),
    "pga_g": (0.01, 3.0),
    "wind_speed_ms": (0.1, 60.0),
    "speed_noise": (0.01, 1.5),
    "position_noise_m": (0.001, 0.2),
}
# starting values of the perception-noise leaves (no config key: only the Physion push field reads them; Weber
# fractions for seen speed are ~0.1-0.3 in log units, seen positions of a tower's parts a few cm)
PERCEPTION_DEFAULTS = {"speed_noise": 0.25, "position_noise_m": 0.02}


def init_params(cfg: Config, dtype=jnp.float32) -> Params:
    """Starting parameters from the config: scales 1, restitution, limb masses, tau, quake, wind (and the
    perception noises, ``PERCEPTION_DEFAULTS``)."""
    phys = {
        "mass_scale": 1.0,
        "friction_scale": 1.0,
        "restitution": cfg.physics.restitution,
        "hand_mass_kg": cfg.human.hand_mass_kg,
        "foot_mass_kg": cfg.human.foot_mass_kg,
        "motion_scale": cfg.human.motion_scale,
        "tau": cfg.risk.tau,
        "path_temperature": cfg.human.path_temperature,
        "pga_g": cfg.earthquake.pga_g,
        "wind_speed_ms": cfg.wind.speed_ms,
        **PERCEPTION_DEFAULTS,
    }
    return from_physical(phys, dtype=dtype)


def from_physical(values: dict, base: Params | None = None, dtype=jnp.float32) -> Params:
    """Params from physical values (missing keys taken from ``base``). Unknown or out-of-bound -> InputError."""
    leaves = {} if base is None else {k: v for k, v in base._asdict().items()}
    for name, v in values.items():
        if name not in PHYSICAL:
            raise InputError(f"unknown parameter {name!r}; known: {', '.join(sorted(PHYSICAL))}")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise InputError(f"parameter {name!r} must be a number, got {v!r}") from None
        lo, hi = BOUNDS[name]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise InputError(f"parameter {name}={v} is outside its bounds [{lo}, {hi}]; fix params.json")
        leaf, fwd, _ = PHYSICAL[name]
        leaves[leaf] = fwd(v)
    missing = [f for f in Params._fields if f not in leaves]
    if missing:
        raise InputError(f"parameters missing: {missing}")
    return Params(**{k: jnp.asarray(leaves[k], dtype) for k in Params._fields})


def to_physical(params: Params) -> dict[str, float]:
    out = {}
    for name, (leaf, _, back) in PHYSICAL.items():
        out[name] = float(back(float(getattr(params, leaf))))
    return out

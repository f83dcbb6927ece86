"""``Params``: the one pytree of differentiable model parameters, kept unconstrained.

Every leaf is a float scalar in an unconstrained space (log, or logit for the restitution in [0, 1]); the
properties give the physical value.  ``init_params(cfg)`` builds the starting point from the config (material
defaults, quake strength, wind speed, ...); ``to_physical`` / ``from_physical`` convert to and from a plain
dict (params.json, risk.json).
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
    log_strong_motion_s: log effective strong-motion duration of the earthquake, s (sets its pulse count
                         ``2 f T``; the reference envelope's energy-equivalent duration is 1.85 s).
    log_pulse_freq_ratio: log frequency of the quake's damaging half-cycle pulses over its ground-filter
                         frequency f_g (the Clough-Penzien acceleration spectrum peaks at 0.83 f_g, its
                         velocity spectrum's median is 0.51 f_g).
    log_roll_after_share: log share of the quake's 3 s record still to come when a cylinder topples (from
                         then on it rolls freely on its side: ``fields.lying_roll_off``); the reference's
                         strongest pulse along a direction comes at 1.25 s (median), a share 0.58.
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
    log_strong_motion_s: Array
    log_pulse_freq_ratio: Array
    log_roll_after_share: Array  # earthquake (lying cylinders' roll-off)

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
    def strong_motion_s(self):
        return jnp.exp(self.log_strong_motion_s)

    @property
    def pulse_freq_ratio(self):
        return jnp.exp(self.log_pulse_freq_ratio)

    @property
    def roll_after_share(self):
        return jnp.exp(self.log_roll_after_share)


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
    "strong_motion_s": ("log_strong_motion_s", math.log, math.exp),
    "pulse_freq_ratio": ("log_pulse_freq_ratio", math.log, math.exp),
    "roll_after_share": ("log_roll_after_share", math.log, math.exp),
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
    # the reference quake's envelope: a flat 1.6 s (0.4-2 s) plus the ramp and the decay at most (2.6 s)
    "strong_motion_s": (1.6, 2.6),
    # the reference's Clough-Penzien spectrum (scripts/derive_quake_defaults.py): from its velocity spectrum's
    # median (0.51 f_g) to the ground filter's own frequency
    "pulse_freq_ratio": (0.5, 1.0),
    # a topple comes in the reference envelope's flat part, 0.4-2 s of its 3 s record: 1/3 to 13/15 to come
    "roll_after_share": (1.0 / 3.0, 13.0 / 15.0),
}


def init_params(cfg: Config, dtype=jnp.float32) -> Params:
    """Starting parameters from the config: scales 1, restitution, limb masses, tau, quake, wind."""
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
        "strong_motion_s": cfg.earthquake.strong_s,
        "pulse_freq_ratio": cfg.earthquake.pulse_freq_ratio,
        "roll_after_share": cfg.earthquake.roll_after_share,
    }
    return from_physical(phys, dtype=dtype)


class Space:
    """The physical names of a parameter pytree: a NamedTuple class ``cls`` of unconstrained scalar leaves,
    each physical name's (leaf, to unconstrained, from unconstrained) in ``physical`` and its bounds in
    ``bounds``.

    ``Joint(a, b, ...)`` is the same interface over a tuple of such pytrees (the engine's ``Params`` with an
    experiment's own leaves), so fitting code (``calibrate``) needs no knowledge of which leaves exist.
    """

    def __init__(self, cls, physical: dict, bounds: dict):
        self.cls, self.physical, self.bounds = cls, physical, bounds

    @property
    def names(self) -> list[str]:
        return list(self.physical)

    def from_physical(self, values: dict, base=None, dtype=jnp.float32):
        """Leaves from physical values (missing keys from ``base``). Unknown or out-of-bound -> InputError."""
        leaves = {} if base is None else dict(base._asdict())
        for name, v in values.items():
            if name not in self.physical:
                raise InputError(f"unknown parameter {name!r}; known: {', '.join(sorted(self.physical))}")
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"parameter {name!r} must be a number, got {v!r}") from None
            lo, hi = self.bounds[name]
            if not (math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"parameter {name}={v} is outside its bounds [{lo}, {hi}]; fix params.json")
            leaf, fwd, _ = self.physical[name]
            leaves[leaf] = fwd(v)
        missing = [f for f in self.cls._fields if f not in leaves]
        if missing:
            raise InputError(f"parameters missing: {missing}")
        return self.cls(**{k: jnp.asarray(leaves[k], dtype) for k in self.cls._fields})

    def to_physical(self, theta) -> dict[str, float]:
        """Physical values, clamped to the bounds: a default on a bound (the fitted quake pulses) must survive
        the float32 round trip through its unconstrained leaf and back (``from_physical`` refuses outside)."""
        return {name: min(max(float(back(float(getattr(theta, leaf)))), self.bounds[name][0]),
                          self.bounds[name][1])
                for name, (leaf, _, back) in self.physical.items()}

    def box(self, dtype=jnp.float32):
        """``(lo, hi)``: the bounds mapped to the unconstrained leaves (the maps are monotone increasing)."""
        lo, hi = {}, {}
        for name, (leaf, fwd, _) in self.physical.items():
            a, b = self.bounds[name]
            lo[leaf], hi[leaf] = fwd(max(a, 1e-6)), fwd(min(b, 1 - 1e-6) if fwd is _logit else b)
        return (self.cls(**{k: jnp.asarray(lo[k], dtype) for k in self.cls._fields}),
                self.cls(**{k: jnp.asarray(hi[k], dtype) for k in self.cls._fields}))

    def frozen(self, names) -> object:
        """The pytree of Python bools: True for every leaf not named (``optax.transforms.freeze``'s mask)."""
        self.check(names)
        leaves = {self.physical[n][0] for n in names if n in self.physical}
        return self.cls(**{k: k not in leaves for k in self.cls._fields})

    def check(self, names) -> None:
        bad = [n for n in names if n not in self.physical]
        if bad:
            raise InputError(f"--fit: unknown parameter {bad[0]!r}; "
                             f"known: {', '.join(sorted(self.physical))}")
        if not names:
            raise InputError("--fit: name at least one parameter, e.g. --fit friction_scale,motion_scale")


class Joint(Space):
    """``Space`` over a tuple of parameter pytrees (names must not repeat across them)."""

    def __init__(self, *spaces: Space):
        self.spaces = spaces
        physical, bounds = {}, {}
        for sp in spaces:
            physical.update(sp.physical)
            bounds.update(sp.bounds)
        assert len(physical) == sum(len(sp.physical) for sp in spaces), \
            "a physical name repeats across spaces"
        self.cls, self.physical, self.bounds = tuple, physical, bounds

    def from_physical(self, values: dict, base=None, dtype=jnp.float32):
        for name in values:
            if name not in self.physical:
                raise InputError(f"unknown parameter {name!r}; known: {', '.join(sorted(self.physical))}")
        bases = base if base is not None else (None,) * len(self.spaces)
        return tuple(sp.from_physical({k: v for k, v in values.items() if k in sp.physical}, b, dtype)
                     for sp, b in zip(self.spaces, bases, strict=True))

    def to_physical(self, theta) -> dict[str, float]:
        return {k: v for sp, t in zip(self.spaces, theta, strict=True) for k, v in sp.to_physical(t).items()}

    def box(self, dtype=jnp.float32):
        lo, hi = zip(*(sp.box(dtype) for sp in self.spaces), strict=True)
        return tuple(lo), tuple(hi)

    def frozen(self, names):
        self.check(names)
        return tuple(sp.frozen([n for n in names if n in sp.physical]) if any(n in sp.physical for n in names)
                     else sp.cls(**{k: True for k in sp.cls._fields}) for sp in self.spaces)


PARAMS = Space(Params, PHYSICAL, BOUNDS)


def from_physical(values: dict, base: Params | None = None, dtype=jnp.float32) -> Params:
    """Params from physical values (missing keys taken from ``base``). Unknown or out-of-bound ->
    InputError."""
    return PARAMS.from_physical(values, base, dtype)


def to_physical(params: Params) -> dict[str, float]:
    return PARAMS.to_physical(params)

"""The reference disturbances behind the stored simulated truth: field strings -> ``FieldConfig``, quake
records, gust noise, and the one copy of every constant that defines them.

Each number here is the one stated in ``../shared/notes/physics-sim.md``, section "The reference disturbances
behind the simulated truth" (the oracle that wrote ``../shared/data/oracle_dev*/truth``); the validator
follows it so that its Monte-Carlo P(fall) can be compared with the stored truth.

* Trial: the scene settles ``SETTLE_S`` (0.5 s) once, the disturbance lasts 3 s, the scene is then
  watched up to ``POST_S`` (1.5 s) more (stopping early when everything rests). fell = the centre ends
  >= ``FALL_DROP`` (0.2 m) below its settled height or outside its support's footprint; toppled = tilted
  > ``TOPPLE_DEG`` (45 deg) and not fallen.
* ``earthquake_<a>g``: horizontal ground acceleration, x and y independent, no vertical part. Per trial a
  ground frequency f_g ~ U(1.5, 5) Hz (w_g = 2 pi f_g); white noise filtered (zero phase, on the amplitude
  spectrum) by the Clough-Penzien spectrum: Kanai-Tajimi
  ``|H|^2 = (w_g^4 + (2 z_g w_g w)^2) / ((w_g^2 - w^2)^2 + (2 z_g w_g w)^2)``, z_g = 0.6, times the
  high-pass ``w^4 / ((w^2 - w_f^2)^2 + (2 z_f w_f w)^2)``, w_f = 0.3 w_g, z_f = 0.7. Envelope
  ``(t / 0.4)^2`` to 0.4 s, 1 to 2 s, then ``exp(-3 (t - 2) / (3 - 2))``. Scaled so that
  ``max_t |(a_x, a_y)| = a g``. Furniture is anchored: the ground acceleration enters the ground-frame
  simulation as a time-varying gravity vector (exact). Params: ``pga_g``, ``f_lo``, ``f_hi``, ``zeta_g``,
  ``hp_ratio``, ``zeta_f``, ``ramp``, ``strong``, ``decay_rate``, ``duration``.
* ``wind_<U>``: horizontal drag ``0.5 rho C_d A |v_rel| v_rel`` at each object's centre, rho = 1.2 kg/m^3,
  v_rel the wind minus the object's horizontal velocity, A the area normal to the wind at the current pose
  (re-computed every ``area_every`` = 10 steps); C_d is the object's ``cd`` (``scene.spec``: 1.05 for
  boxes, 0.9 for cylinders unless the scene gives ``cd``). Direction uniform over the circle per trial, or
  the given ``direction_deg`` +- ``jitter_deg`` (15) uniform, constant over the trial. Speed
  ``U max(0, 1 + 0.25 g(t))``, g an Ornstein-Uhlenbeck process of unit variance and correlation time
  0.4 s, ramped linearly over the first 0.3 s. Shelter: five rays cast upwind from the object (its centre,
  +-0.6 of its half-width across the wind, +-0.6 of its half-height up and down, at the current pose),
  each that hits furniture or another object within 1.0 m removes one fifth of the drag (re-cast with the
  area). Params: ``speed``, ``duration``, ``gust``, ``tau``, ``ramp``, ``direction_deg``, ``jitter_deg``,
  ``rho``, ``area_every``, ``ray_frac``, ``ray_reach``.
* ``human``: as ``../shared/notes/human-motion.md``: per trial one passer-by at every piece of furniture with
  an open side: a random point on a random open edge of its footprint, offset outward U(0.1, 0.3) m; a hand
  (vertical capsule r 4 cm, half-length 5 cm, 0.5 kg, U(1, 2) m/s, centre at U(0.7, 1.1) m) and a foot
  (horizontal capsule r 4.5 cm, half-length 10 cm along its motion, 1 kg, U(1, 3) m/s, at U(0.05, 0.15) m),
  each moving along the edge (random sense) turned inward by U(0, 45) deg, for 0.5 s, then removed. Limbs are
  gravity-compensated bodies on slide joints driven by velocity servos limited to +-300 N; they collide with
  objects only. A trial in which no limb's swept capsule comes within reach of any object's bounding sphere is
  not simulated: its outcome is exactly the undisturbed outcome (computed once). Params: ``hand_speed``,
  ``foot_speed`` ((lo, hi) m/s).

The one reading the note leaves open: "+-0.6 of its width / height" is taken as 0.6 of the half-extent (the
offset rays stay inside the object's silhouette, 60 % of the way to its edge); 0.6 of the full extent would
start them outside it and the downward one inside the supporting board.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from fallrisk_jax.errors import InputError

G = 9.81
DT = 0.002
RHO_AIR = 1.2

# trial and fall criterion (physics-sim.md)
SETTLE_S = 0.5
POST_S = 1.5
FALL_DROP = 0.2
TOPPLE_DEG = 45.0


# ----------------------------------------------------------------------------------------------------------
# fields
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldConfig:
    kind: str  # earthquake | wind | human
    params: dict


# the reference disturbances (physics-sim.md); ``quake_accel``'s defaults are these numbers
QUAKE = {"pga_g": 0.5, "f_lo": 1.5, "f_hi": 5.0, "zeta_g": 0.6, "hp_ratio": 0.3, "zeta_f": 0.7, "ramp": 0.4,
         "strong": 2.0, "decay_rate": 3.0, "duration": 3.0}
WIND = {"speed": 12.0, "duration": 3.0, "gust": 0.25, "tau": 0.4, "ramp": 0.3, "direction_deg": None,
        "jitter_deg": 15.0, "rho": RHO_AIR, "area_every": 10, "ray_frac": 0.6, "ray_reach": 1.0}
HUMAN = {"hand_speed": (1.0, 2.0), "foot_speed": (1.0, 3.0), "hand_z": (0.7, 1.1), "foot_z": (0.05, 0.15),
         "offset": (0.1, 0.3), "swing_deg": (0.0, 45.0), "duration": 0.5, "force": 300.0}


def parse_field(field: str, **overrides) -> FieldConfig:
    m = re.fullmatch(r"earthquake(?:_([0-9.]+)g)?", field)
    if m:
        strength = {"pga_g": float(m.group(1))} if m.group(1) else {}
        return FieldConfig("earthquake", {**QUAKE, **strength, **overrides})
    m = re.fullmatch(r"wind(?:_([0-9.]+))?", field)
    if m:
        strength = {"speed": float(m.group(1))} if m.group(1) else {}
        return FieldConfig("wind", {**WIND, **strength, **overrides})
    m = re.fullmatch(r"human(?:_x\d+_derived)?", field)
    if m:
        if field != "human":
            raise InputError(f"field {field!r} is derived (1-(1-p)^N), not simulated; "
                             "validate 'human' instead")
        return FieldConfig("human", {**HUMAN, **overrides})
    raise InputError(f"unknown field {field!r}; use earthquake_<a>g (e.g. earthquake_0.5g), wind_<speed> "
                     f"(e.g. wind_12) or human")


def kanai_tajimi_cp(w: np.ndarray, wg: float, zeta_g: float = QUAKE["zeta_g"],
                    hp_ratio: float = QUAKE["hp_ratio"], zeta_f: float = QUAKE["zeta_f"]) -> np.ndarray:
    """The Clough-Penzien power spectrum's shape at angular frequencies ``w``: Kanai-Tajimi x high-pass."""
    w2, wg2 = w * w, wg * wg
    kt = (wg2 * wg2 + (2 * zeta_g * wg * w) ** 2) / ((wg2 - w2) ** 2 + (2 * zeta_g * wg * w) ** 2)
    wf = hp_ratio * wg
    hp = w2 * w2 / ((w2 - wf * wf) ** 2 + (2 * zeta_f * wf * w) ** 2)
    return kt * hp


def quake_envelope(t: np.ndarray, ramp: float = QUAKE["ramp"], strong: float = QUAKE["strong"],
                   duration: float = QUAKE["duration"],
                   decay_rate: float = QUAKE["decay_rate"]) -> np.ndarray:
    """``(t / ramp)^2`` up to ``ramp``, 1 up to ``strong``, then
    ``exp(-decay_rate (t - strong) / (T - strong))`` (T = ``duration``)."""
    decay = np.exp(-decay_rate * np.maximum(t - strong, 0.0) / max(duration - strong, 1e-12))
    return np.where(t < ramp, (t / ramp) ** 2, np.where(t <= strong, 1.0, decay))


def quake_accel(rng: np.random.Generator, pga_g: float, dt: float = DT, duration: float = QUAKE["duration"],
                f_lo: float = QUAKE["f_lo"], f_hi: float = QUAKE["f_hi"], zeta_g: float = QUAKE["zeta_g"],
                hp_ratio: float = QUAKE["hp_ratio"], zeta_f: float = QUAKE["zeta_f"],
                ramp: float = QUAKE["ramp"], strong: float = QUAKE["strong"],
                decay_rate: float = QUAKE["decay_rate"]) -> np.ndarray:
    """Horizontal ground acceleration ``[n, 2]`` (m/s^2): enveloped Clough-Penzien noise, peak ``pga_g`` g."""
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    wg = 2 * np.pi * rng.uniform(f_lo, f_hi)
    spec = np.fft.rfft(rng.standard_normal((2, n)), axis=1)
    w = 2 * np.pi * np.fft.rfftfreq(n, dt)
    amp = np.sqrt(kanai_tajimi_cp(w, wg, zeta_g, hp_ratio, zeta_f))
    a = np.fft.irfft(spec * amp, n, axis=1) * quake_envelope(t, ramp, strong, duration, decay_rate)
    peak = np.hypot(a[0], a[1]).max()
    return (a * (pga_g * G / peak)).T


def gust_factor(rng: np.random.Generator, n: int, dt: float = DT, gust: float = WIND["gust"],
                tau: float = WIND["tau"], ramp: float = WIND["ramp"]) -> np.ndarray:
    """Wind speed / mean speed ``[n]``: ``max(0, 1 + gust g(t)) min(1, t / ramp)``, g a unit OU process."""
    t = np.arange(n) * dt
    f = np.maximum(0.0, 1.0 + gust * _ou(rng, n, dt, tau, 1.0))
    return f * np.clip(t / ramp, 0.0, 1.0) if ramp > 0 else f


def wind_direction(rng: np.random.Generator, direction_deg: float | None = WIND["direction_deg"],
                   jitter_deg: float = WIND["jitter_deg"]) -> float:
    """The trial's wind heading (rad, towards which it blows): uniform, or ``direction_deg +- jitter_deg``."""
    if direction_deg is None:
        return float(rng.uniform(0.0, 2 * np.pi))
    return math.radians(direction_deg + rng.uniform(-jitter_deg, jitter_deg))


def _ou(rng: np.random.Generator, n: int, dt: float, tau: float, std: float) -> np.ndarray:
    phi = math.exp(-dt / tau)
    s = std * math.sqrt(1 - phi * phi)
    x = np.empty(n)
    x[0] = rng.normal(0, std)
    e = rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + s * e[k]
    return x

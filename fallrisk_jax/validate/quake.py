"""Disturbances the validator applies: field strings -> ``FieldConfig``, quake records, gust noise.

Fields (``field`` string, extra keyword parameters override the defaults):

* ``earthquake_<a>g``: Kanai-Tajimi filtered noise (ground frequency U(1.5, 5) Hz per trial, damping 0.6),
  band 0.2-25 Hz, independent x / y, envelope: linear ramp 0-0.4 s, strong to 2 s, linear decay to 3 s, scaled
  so that the peak horizontal magnitude is a*g. Furniture is anchored, so it is applied in the ground frame as
  a time-varying gravity vector (exact). Params: ``pga_g``, ``f_lo``, ``f_hi``, ``zeta``.
* ``wind_<U>``: drag 0.5 rho Cd A |v_rel| v_rel at the COM, A the area normal to the wind at the current pose,
  times an exposure factor = share of 5 upwind rays (``mj_ray``, from the COM and +-40 % across / up) not
  blocked by other geometry (updated every 20 ms); speed U (12) with Ornstein-Uhlenbeck gusts (std 12.5 %,
  clipped +-25 %, tau 0.4 s) for 3 s; direction uniform per trial with OU jitter (std 7.5 deg, clipped +-15
  deg). rho = 1.2 kg/m^3. Params: ``speed``, ``duration``, ``gust``, ``tau``, ``jitter_deg``.
* ``human``: per trial one passer-by at every piece of furniture with an open side: a random point on a random
  open edge of its footprint, offset outward U(0.1, 0.3) m; a hand (vertical capsule r 4 cm, half-length 5 cm,
  0.5 kg, U(1, 2) m/s, centre at U(0.7, 1.1) m) and a foot (horizontal capsule r 4.5 cm, half-length 10 cm
  along its motion, 1 kg, U(1, 3) m/s, at U(0.05, 0.15) m), each moving along the edge (random sense) turned
  inward by U(0, 45) deg, for 0.5 s, then removed. Limbs are gravity-compensated bodies on slide joints driven
  by velocity servos limited to +-300 N; they collide with objects only. A trial in which no limb's swept
  capsule comes within reach of any object's bounding sphere is not simulated: its outcome is exactly the
  undisturbed outcome (computed once). Params: ``hand_speed``, ``foot_speed`` ((lo, hi) m/s).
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


# ----------------------------------------------------------------------------------------------------------
# fields
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldConfig:
    kind: str  # earthquake | wind | human
    params: dict


# the oracle's disturbances (``quake_accel``'s defaults are the same numbers)
QUAKE = {"pga_g": 0.5, "f_lo": 1.5, "f_hi": 5.0, "zeta": 0.6, "ramp": 0.4, "strong": 2.0, "duration": 3.0}
WIND = {"speed": 12.0, "duration": 3.0, "gust": 0.25, "tau": 0.4, "jitter_deg": 15.0, "rho": RHO_AIR}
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


def quake_accel(rng: np.random.Generator, pga_g: float, dt: float = DT, duration: float = QUAKE["duration"],
                f_lo: float = QUAKE["f_lo"], f_hi: float = QUAKE["f_hi"], zeta: float = QUAKE["zeta"],
                ramp: float = QUAKE["ramp"], strong: float = QUAKE["strong"]) -> np.ndarray:
    """Horizontal ground acceleration ``[n, 2]`` (m/s^2): Kanai-Tajimi filtered band-limited noise."""
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    fg = rng.uniform(f_lo, f_hi)
    wg = 2 * np.pi * fg
    spec = np.fft.rfft(rng.standard_normal((2, n)), axis=1)
    f = np.fft.rfftfreq(n, dt)
    w = 2 * np.pi * f
    H = (wg ** 2 + 2j * zeta * wg * w) / (wg ** 2 - w ** 2 + 2j * zeta * wg * w)
    band = (f >= 0.2) & (f <= 25.0)
    a = np.fft.irfft(spec * H * band, n, axis=1)
    env = np.clip(t / ramp, 0, 1) * np.where(t <= strong, 1.0,
                                             np.clip((duration - t) / (duration - strong), 0, 1))
    a = a * env
    peak = np.hypot(a[0], a[1]).max()
    return (a * (pga_g * G / peak)).T


def _ou(rng: np.random.Generator, n: int, dt: float, tau: float, std: float) -> np.ndarray:
    phi = math.exp(-dt / tau)
    s = std * math.sqrt(1 - phi * phi)
    x = np.empty(n)
    x[0] = rng.normal(0, std)
    e = rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + s * e[k]
    return x

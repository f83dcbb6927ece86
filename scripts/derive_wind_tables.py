"""Derive the wind field's gust tables from the reference gust process behind the stored truth.

    PYTHONPATH=. python scripts/derive_wind_tables.py [--paths 4000] [--seed 0] [--out TABLES.json]

The reference (physics-sim.md, ``validate.quake.gust_factor``, 2 ms steps): speed ``U G(t)``,
``G = max(0, 1 + 0.25 g(t)) min(1, t / 0.3 s)``, g an Ornstein-Uhlenbeck process of unit variance and
0.4 s correlation time, for 3 s; drag ``F = F_mean G^2`` (``F_mean`` at the mean speed U). Each path is one
trial of the validator's own gust generator. Written (quantiles at the levels ``(j + 1/2) / Q``):

* ``peak``: ``max_t G`` (a quasi-static body: it tips or slides the instant the force crosses its threshold).
* ``tip``: the effective peak gust factor of a rocking block of rate ``p``. Linearised about its pivot
  edge, a block (lever ``d``, COM height ``h``, ``I_O = m rho^2`` about the edge) lifted by a force at its COM
  obeys, with ``phi = theta / (d / h)``, ``phi'' = p^2 ((G / c)^2 - 1 + phi)``, ``p^2 = g h / rho^2``: the
  force beyond the tipping threshold ``(G / c)^2 - 1`` lifts it and the falling restoring moment (``+ phi``,
  its COM moving over the edge) speeds it up; it lands plastically (``phi = phi' = 0``) and is over at
  ``phi = 1`` (past there gravity alone finishes it). ``c*`` per path is the largest threshold ``c`` (gust
  factor at which ``F h = m g d``) that still tips it (bisection): P(tip) = P(c* >= c). A slow block (small
  ``p``) cannot follow the gust's brief spikes: ``c*`` falls below ``max G`` as ``p`` falls.
* ``slide``: the travel of a Coulomb block in units of ``A = F_mean / m`` (m/s^2): ``x'' = A (G^2 - c^2)``
  while it moves or while ``G > c`` (``c^2 = mu g / A``: kinetic = static friction, as MuJoCo's), at rest
  otherwise; after the 3 s it coasts to rest at ``mu g`` for at most the 1.5 s the trial watches. The travel
  is ``A x Psi(c)``, ``Psi`` tabulated against ``c``. (The object's own speed, at most a few per cent of the
  wind's, is not subtracted.)

``--out`` defaults to ``fallrisk_jax/data/gust_tables.json`` (what the engine reads).
Last line: one JSON object (path count, median peak, a few table entries).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fallrisk_jax.report.atomic import atomic_path
from fallrisk_jax.validate.quake import DT, POST_S, WIND, gust_factor

LEVELS = 40  # quantile levels stored: (j + 1/2) / LEVELS
RATES = (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0)  # 1/s
C_GRID = tuple(np.round(np.arange(0.0, 2.6001, 0.025), 4))


def gust_paths(n_paths: int, seed: int) -> np.ndarray:
    """``[paths, steps]`` gust factors G(t), one validator trial's gust each (``gust_factor``)."""
    n = int(round(WIND["duration"] / DT))
    seqs = np.random.SeedSequence(seed).spawn(n_paths)
    return np.stack([gust_factor(np.random.default_rng(s), n, DT, WIND["gust"], WIND["tau"], WIND["ramp"])
                     for s in seqs])


def tips(G2: np.ndarray, c: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``[R, paths]`` bool: does the linearised rocking block of rate ``p [R, 1]`` with threshold ``c [R,
    paths]`` go over under the gusts ``G2 = G^2 [paths, steps]``?"""
    phi = np.zeros(c.shape)
    om = np.zeros(c.shape)
    over = np.zeros(c.shape, bool)
    p2dt = p * p * DT
    inv = 1.0 / (c * c)
    for k in range(G2.shape[1]):
        eps = G2[None, :, k] * inv - 1.0
        lifted = (phi > 0.0) | (eps > 0.0)
        om = np.where(lifted, om + p2dt * (eps + phi), 0.0)
        phi = phi + om * DT
        landed = phi < 0.0
        phi = np.where(landed, 0.0, phi)
        om = np.where(landed, 0.0, om)
        over |= phi >= 1.0
        phi = np.where(over, 1.0, phi)  # frozen once over
        om = np.where(over, 0.0, om)
    return over


def critical_gust(G: np.ndarray, rates, iters: int = 18) -> np.ndarray:
    """``[R, paths]``: the largest threshold gust factor ``c*`` that still tips a block of each rate."""
    G2 = G * G
    p = np.asarray(rates, float)[:, None]
    lo = np.zeros((len(rates), G.shape[0]))
    hi = np.broadcast_to(G.max(axis=1) + 1e-6, lo.shape).copy()  # c above max G never tips it
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        t = tips(G2, mid, p)
        lo = np.where(t, mid, lo)
        hi = np.where(t, hi, mid)
    return lo


def slide_travel(G: np.ndarray, c_grid) -> np.ndarray:
    """``[C, paths]`` travel ``Psi(c)`` of the Coulomb block in units of ``A`` (see the module text)."""
    G2 = G * G
    c2 = np.asarray(c_grid, float)[:, None] ** 2
    v = np.zeros((len(c_grid), G.shape[0]))
    x = np.zeros_like(v)
    for k in range(G2.shape[1]):
        a = G2[None, :, k] - c2
        v = np.where((v > 0.0) | (a > 0.0), np.maximum(v + a * DT, 0.0), 0.0)
        x += v * DT
    t_stop = np.minimum(v / np.maximum(c2, 1e-12), POST_S)  # coasting at mu g = c^2 A, watched <= POST_S
    return x + v * t_stop - 0.5 * c2 * t_stop ** 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paths", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "fallrisk_jax" / "data"
                                         / "gust_tables.json"))
    a = ap.parse_args()
    G = gust_paths(a.paths, a.seed)
    levels = (np.arange(LEVELS) + 0.5) / LEVELS
    q = lambda x: np.quantile(x, levels, axis=-1).T  # noqa: E731  [rows, LEVELS]
    peak = np.quantile(G.max(axis=1), levels)
    tip = q(critical_gust(G, RATES))
    slide = q(slide_travel(G, C_GRID))
    out = {
        "source": "derived by scripts/derive_wind_tables.py from the reference gust process "
                  "(validate.quake.gust_factor: physics-sim.md)",
        "process": {k: WIND[k] for k in ("duration", "gust", "tau", "ramp")} | {"dt": DT, "post_s": POST_S},
        "paths": a.paths, "seed": a.seed,
        "levels": [round(float(x), 6) for x in levels],
        "peak": [round(float(x), 5) for x in peak],
        "tip_rate": list(RATES),
        "tip": [[round(float(x), 5) for x in row] for row in tip],
        "slide_c": [float(c) for c in C_GRID],
        "slide": [[float(f"{x:.5g}") for x in row] for row in slide],
    }
    path = Path(a.out)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(out, indent=0) + "\n")
    i7 = RATES.index(7.0)
    i1 = int(np.argmin(np.abs(np.asarray(C_GRID) - 1.2)))
    print(json.dumps({"paths": a.paths, "out": path.name, "median_peak": round(float(np.median(peak)), 4),
                      "median_tip_p7": round(float(tip[i7, LEVELS // 2]), 4),
                      "median_slide_c1.2": float(f"{slide[i1, LEVELS // 2]:.4g}"),
                      "mean_G2": round(float(np.mean(G * G)), 4)}))


if __name__ == "__main__":
    main()

"""Derive the engine's quake constants from the reference quake behind the stored truth (physics-sim.md).

    PYTHONPATH=. python scripts/derive_quake_defaults.py [--trials 400] [--seed 0]

The reference: per trial f_g ~ U[1.5, 5] Hz, white noise on both horizontal axes filtered by the
Clough-Penzien amplitude spectrum (Kanai-Tajimi z_g = 0.6 times the high-pass w_f = 0.3 w_g, z_f = 0.7), the
envelope
(t / 0.4)^2 to 0.4 s, 1 to 2 s, exp(-3 (t - 2)) to 3 s, scaled so that max_t |(a_x, a_y)| = pga; 2 ms steps.
Printed:
* ``energy_duration_s``: int e(t)^2 dt of the envelope, the duration of a flat record with the same energy
  (the engine's ``earthquake.strong_s``: 2 f T half-cycles);
* ``component_peak_share``: median over trials of max_t |a . u| / max_t |a| for a fixed horizontal u: the peak
  of the shaking along one direction as a share of the pga (the magnitude's peak);
* ``roll_survival`` (``fields.ROLL_SURVIVAL``, rows ``ROLL_T0``, columns ``ROLL_Y``): over the validator's
  records (``validate.quake.quake_accel``, 600 at unit pga, the 1.5 s watched after them appended as zeros),
  the share in which a free body (a lying cylinder, before its 2/3 mobility) at rest on the support at
  ``t0`` moves, in one sense along a random horizontal axis, farther than ``y x pga x pgd_per_pga_s2``:
  its excursion is ``-(u_g(t) - u_g(t0) - v_g(t0) (t - t0))``, both senses pooled;
* ``peak_time_s``: the median time of the largest ``|a . u|`` along a random direction (a topple on the
  strongest pulse: ``Params.roll_after_share = 1 - t / 3 s``).
Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from fallrisk_jax.engine.fields import ROLL_T0, ROLL_Y
from fallrisk_jax.validate.quake import POST_S, quake_accel

DT = 0.002
PGD_PER_PGA_S2 = 0.0427  # config earthquake.pgd_per_pga_s2 (tests/test_sim.py measures it)
DURATION = 3.0


def envelope(t: np.ndarray) -> np.ndarray:
    return np.where(t < 0.4, (t / 0.4) ** 2, np.where(t <= 2.0, 1.0, np.exp(-3.0 * (t - 2.0) / (3.0 - 2.0))))


def trace(rng: np.random.Generator, f_g: float) -> np.ndarray:
    """``[T, 2]`` a reference ground acceleration (unscaled)."""
    n = int(round(DURATION / DT))
    t = np.arange(n) * DT
    w = 2 * np.pi * np.fft.rfftfreq(n, DT)
    wg, zg = 2 * np.pi * f_g, 0.6
    wf, zf = 0.3 * wg, 0.7
    kt = (wg ** 4 + (2 * zg * wg * w) ** 2) / ((wg ** 2 - w ** 2) ** 2 + (2 * zg * wg * w) ** 2)
    hp = w ** 4 / ((w ** 2 - wf ** 2) ** 2 + (2 * zf * wf * w) ** 2)
    amp = np.sqrt(kt * hp)
    out = []
    for _ in range(2):
        spec = np.fft.rfft(rng.standard_normal(n)) * amp
        out.append(np.fft.irfft(spec, n) * envelope(t))
    return np.stack(out, -1)


def roll_survival(n_records: int = 600, seed: int = 11) -> tuple[list[list[float]], float]:
    """``(table [len(ROLL_T0)][len(ROLL_Y)], median peak time s)`` as described in the module doc."""
    g = 9.81
    recs = np.stack([np.vstack([quake_accel(np.random.default_rng(s), 1.0 / g),
                                np.zeros((int(round(POST_S / DT)), 2))])
                     for s in np.random.SeedSequence(seed).spawn(n_records)])
    ang = np.random.default_rng(0).uniform(0, 2 * np.pi, n_records)
    e = np.stack([np.cos(ang), np.sin(ang)], -1)  # the rolling axis
    u = np.stack([-e[:, 1], e[:, 0]], -1)  # the topple direction
    n_rec = int(round(DURATION / DT))
    peak_t = np.argmax(np.abs(np.einsum("rtc,rc->rt", recs[:, :n_rec], u)), axis=1) * DT
    a_e = np.einsum("rtc,rc->rt", recs, e)
    table = []
    for t0 in ROLL_T0:
        a = a_e[:, int(round(t0 / DT)):]
        x = np.cumsum(np.cumsum(a, axis=1) * DT, axis=1) * DT  # the ground's move since t0 less v_g(t0) t
        z = np.concatenate([(-x).max(axis=1), x.max(axis=1)]) / PGD_PER_PGA_S2
        table.append([round(float(np.mean(z > y)), 4) for y in ROLL_Y])
    return table, float(np.median(peak_t))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    t = np.arange(0, DURATION, 1e-4)
    energy = float(np.sum(envelope(t) ** 2) * 1e-4)
    shares = []
    for _ in range(a.trials):
        x = trace(rng, rng.uniform(1.5, 5.0))
        mag = np.max(np.linalg.norm(x, axis=1))
        ang = rng.uniform(0, 2 * np.pi)
        shares.append(np.max(np.abs(x @ np.array([np.cos(ang), np.sin(ang)]))) / mag)
    shares = np.array(shares)
    table, peak_t = roll_survival()
    out = {"roll_survival": table, "peak_time_s": round(peak_t, 4),
           "roll_after_share_at_peak": round(1.0 - peak_t / DURATION, 4),
           "energy_duration_s": round(energy, 4), "component_peak_share": round(float(np.median(shares)), 4),
           "component_peak_share_q10_q90": [round(float(q), 4) for q in np.quantile(shares, [0.1, 0.9])],
           "trials": a.trials, "seed": a.seed}
    print(f"envelope energy-equivalent duration {energy:.3f} s; component peak / magnitude peak: "
          f"median {np.median(shares):.3f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()

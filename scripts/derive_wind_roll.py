"""Derive the wind's lying-cylinder roll table from the reference wind in the validator (MuJoCo).

    PYTHONPATH=. python scripts/derive_wind_roll.py [--side 4] [--trials 400] [--seed 2] [--out ROLL.json]

A cylinder the reference wind topples lies on its side with its axis about along the wind and rolls freely
(the reference's cylinders have no rolling friction): it does not stay where it landed but drifts across the
wind for the rest of the trial (MuJoCo: a few cm in most topples, 0.1-0.2 m in a few). Near an open edge at
+-90 deg of the wind it rolls off: the stored truth drops cylinders that toppled toward a shelf's back this
way, which the engine, that kept every toppled object on a walled support, gave exactly 0.

Measured here on the validator itself (``validate.sim.SceneSim``, physics-sim.md's wind, 12 m/s, uniform
directions): ``side x side`` cylinders drawn (seeded) over the bottles and vases that wind topples (radius
0.03-0.05 m, height 0.22-0.36 m, density 300-1500 kg/m^3) stand on the floor 3 m apart (no edges, no
shelter, no collisions), ``trials`` trials. For every object that toppled in a trial (tilt over 60 deg at
some time in the wind, or toppled at the end), its signed excursion ``e`` across the wind (final COM less
settled COM, along the wind's left normal). Written: ``roll_y`` (m) and ``roll``, the share of the events in
which the excursion in one sense beats ``y`` (both senses pooled: ``(#(e > y) + #(-e > y)) / (2 N)``). Past
the 90th percentile of ``|e|`` the tail is the exponential one fitted to the excesses there (peaks over a
threshold; its mean excess is the scale), so that a far edge gets a small chance, not an exact 0 that the
finite sample would give.

``--out`` defaults to ``fallrisk_jax/data/wind_roll.json`` (what ``engine.wind`` reads). Last line: one JSON
object (events, a few table entries).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
from pathlib import Path

import numpy as np

from fallrisk_jax.report.atomic import atomic_path
from fallrisk_jax.scene.spec import parse_scene
from fallrisk_jax.validate.quake import DT, gust_factor, parse_field, wind_direction
from fallrisk_jax.validate.sim import SceneSim

ROLL_Y = tuple(float(y) for y in np.round(np.concatenate([np.arange(0.0, 0.3, 0.01),
                                                          np.arange(0.3, 1.01, 0.05)]), 4))  # m
TOPPLED_DEG = 60.0
TAIL_Q = 0.9  # the exponential tail starts at this quantile of |e|


def scene(side: int, seed: int, spacing: float = 3.0) -> dict:
    """A room of ``side x side`` cylinders on the floor, ``spacing`` m apart (seeded sizes and densities)."""
    rng = np.random.default_rng(seed)
    objs = []
    for i in range(side * side):
        r, h, rho = rng.uniform(0.03, 0.05), rng.uniform(0.22, 0.36), rng.uniform(300.0, 1500.0)
        x, y = (i % side - (side - 1) / 2) * spacing, (i // side - (side - 1) / 2) * spacing
        objs.append({"name": f"cyl_{i}", "kind": "bottle", "shape": "cylinder", "radius": round(r, 4),
                     "height": round(h, 4), "support": "floor", "at": [x, y], "yaw_deg": 0.0,
                     "density": round(rho)})
    size = side * spacing + 2.0
    return {"name": "wind_roll", "room": {"size": [size, size]}, "floor": {"friction": 0.6},
            "defaults": {"density": 700, "friction": 0.6}, "furniture": [], "objects": objs}


class RollSim(SceneSim):
    """The validator's wind trial (``SceneSim._wind``), also recording the heading and each object's
    largest tilt during the wind."""

    def _wind(self, rng):
        p = self.field.params
        n = int(round(p["duration"] / DT))
        th = wind_direction(rng, p["direction_deg"], p["jitter_deg"])
        speed = p["speed"] * gust_factor(rng, n, DT, p["gust"], p["tau"], p["ramp"])
        dvec = np.array([math.cos(th), math.sin(th), 0.0])
        coef = np.zeros(self.n)
        self.theta, self.max_tilt = th, np.zeros(self.n)
        for k in range(n):
            if k % int(p["area_every"]) == 0:
                coef = self.drag_coefficients(dvec)
                cz = np.clip(self.d.xmat[self.bid][:, 8], -1.0, 1.0)
                self.max_tilt = np.maximum(self.max_tilt, np.degrees(np.arccos(cz)))
            vrel = speed[k] * dvec[None, :] - self.d.qvel[self.lin_idx]
            vrel[:, 2] = 0.0
            self.d.xfrc_applied[self.bid, :3] = (coef * np.sqrt((vrel * vrel).sum(axis=1)))[:, None] * vrel
            self.mj.mj_step(self.m, self.d)
        self.d.xfrc_applied[:] = 0.0


_W: RollSim | None = None


def _init(spec, field):
    global _W
    _W = RollSim(spec, field)


def _trial(seed) -> np.ndarray:
    """``[n, 2]``: (toppled, excursion across the wind) per object."""
    assert _W is not None
    start = _W.com0[:, :2]  # the settled COMs every trial starts from
    _, top = _W.trial(seed)
    side = np.array([-math.sin(_W.theta), math.cos(_W.theta)])
    e = (_W.d.xipos[_W.bid, :2] - start) @ side
    return np.stack([(_W.max_tilt > TOPPLED_DEG) | top, e], axis=1)


def excursions(side: int, trials: int, seed: int, workers: int = 2) -> np.ndarray:
    """Signed excursions across the wind of every toppled object over ``trials`` validator trials."""
    spec = parse_scene(scene(side, seed), "wind_roll")
    field = parse_field("wind_12")
    seeds = np.random.SeedSequence(seed).spawn(trials)
    if workers <= 1:
        _init(spec, field)
        res = np.concatenate([_trial(s) for s in seeds])
    else:
        with mp.get_context("spawn").Pool(workers, initializer=_init, initargs=(spec, field)) as pool:
            res = np.concatenate(pool.map(_trial, seeds, chunksize=4))
    return res[res[:, 0] > 0, 1]


def survival(e: np.ndarray, ys=ROLL_Y, tail_q: float = TAIL_Q) -> np.ndarray:
    """Per-sense survival ``(#(e > y) + #(-e > y)) / (2 N)`` at ``ys``, with an exponential tail past the
    ``tail_q`` quantile of ``|e|`` (scale: the mean excess over it)."""
    a = np.abs(e)
    y0 = float(np.quantile(a, tail_q))
    lam = float(np.mean(a[a > y0] - y0))
    ys = np.asarray(ys)
    emp = np.array([0.5 * np.mean(a > y) for y in ys])
    tail = 0.5 * np.mean(a > y0) * np.exp(-(ys - y0) / lam)
    return np.where(ys <= y0, emp, tail)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--side", type=int, default=4)
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "fallrisk_jax" / "data"
                                         / "wind_roll.json"))
    a = ap.parse_args()
    e = excursions(a.side, a.trials, a.seed, a.workers)
    s = survival(e)
    out = {"source": "derived by scripts/derive_wind_roll.py from the validator's reference wind (MuJoCo)",
           "speed_ms": 12.0, "side": a.side, "trials": a.trials, "seed": a.seed, "events": int(len(e)),
           "tail_q": TAIL_Q, "roll_y": list(ROLL_Y), "roll": [float(f"{x:.5g}") for x in s]}
    path = Path(a.out)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(out, indent=0) + "\n")
    pick = {f"roll_{y}": float(f"{s[ROLL_Y.index(y)]:.4g}") for y in (0.05, 0.1, 0.2, 0.5)}
    print(json.dumps({"events": int(len(e)), "out": path.name,
                      "median_abs_e": round(float(np.median(np.abs(e))), 4)} | pick))


if __name__ == "__main__":
    main()

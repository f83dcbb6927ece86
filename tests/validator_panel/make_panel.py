"""A simulated panel for parameter recovery: the MuJoCo validator's wind judgments on three rooms, written to
``panel.json`` beside this file: ``python tests/validator_panel/make_panel.py`` (about 5 min on 2 cores).

The rooms (``rooms(world)``) are a 1.2 x 0.8 m table with eight squat boxes (10 x 10 x 5 cm, so they slide
rather than tip) 3-12 cm in from its edges or at its centre, frictions 0.15-0.6, densities 300-500 kg/m^3:
under the reference wind of 12 m/s (``../shared/notes/physics-sim.md``; ``validate.quake.WIND``) their
simulated P(fall) spreads over (0, 1) and is set by friction against drag. Two worlds: ``base`` (the
frictions as written) and ``slippery`` (every object's friction x 0.7). A fit of ``friction_scale`` that
believes the base frictions should find about 1 on the first world's data and 0.7 x that on the second's
(``tests/test_calibrate_mujoco.py``).

The file holds, per world and room, each object's outcome in every trial (``"0110..."``, trial ``i`` seeded
by ``SeedSequence(SEED).spawn(TRIALS)[i]``, so the first ``k`` trials are what ``simulate(..., trials=k)``
gives), and the settings that made them. Nothing here is copied data: this script and the validator made it.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

FIELD = "wind_12"
TRIALS = 60
SEED = 0
WORLDS = {"base": 1.0, "slippery": 0.7}  # world -> factor on every object's friction
N_ROOMS = 3
PANEL = Path(__file__).resolve().parent / "panel.json"


def room(i: int, friction_factor: float = 1.0) -> dict:
    """Room ``i`` of the panel as a scene dict (frictions x ``friction_factor``)."""
    fr = [0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6]
    half = 0.05  # the boxes' half-width
    places = [(-0.4, 0.4 - half - 0.03), (0.2, 0.4 - half - 0.08), (0.6 - half - 0.04, 0.15),
              (0.6 - half - 0.10, -0.2), (0.3, -0.4 + half + 0.05), (-0.25, -0.4 + half + 0.12),
              (-0.6 + half + 0.06, -0.1), (0.0, 0.0)]
    objs = [{"name": f"box{k}", "support": "table", "at": [round(x, 6), round(y, 6)], "yaw_deg": 0,
             "shape": "box", "size": [0.10, 0.10, 0.05], "density": 300 + 100 * (i % 3),
             "friction": round(fr[(k + 3 * i) % 8] * friction_factor, 6)}
            for k, (x, y) in enumerate(places)]
    return {"name": f"panel{i}", "furniture": [
        {"name": "table", "type": "box", "pos": [0, 0], "yaw_deg": 0, "size": [1.2, 0.8, 0.75],
         "open_sides": ["-y", "+x", "+y", "-x"]}], "objects": objs}


def outcomes(spec, trials: int, seed: int) -> dict[str, str]:
    """Per object, the validator's fell/stayed outcome of each trial as a string of 0/1."""
    import numpy as np  # noqa: PLC0415

    from fallrisk_jax.validate.quake import parse_field  # noqa: PLC0415
    from fallrisk_jax.validate.sim import SceneSim  # noqa: PLC0415

    sim = SceneSim(spec, parse_field(FIELD))
    fell = np.array([sim.trial(s)[0] for s in np.random.SeedSequence(seed).spawn(trials)]).reshape(trials, -1)
    return {o.name: "".join(str(int(v)) for v in fell[:, k]) for k, o in enumerate(spec.objects)}


def _one(args):
    world, i = args
    from fallrisk_jax.scene.spec import parse_scene  # noqa: PLC0415

    return world, i, outcomes(parse_scene(room(i, WORLDS[world])), TRIALS, SEED)


def main() -> int:
    import multiprocessing as mp  # noqa: PLC0415

    jobs = [(w, i) for w in WORLDS for i in range(N_ROOMS)]
    with mp.get_context("spawn").Pool(2) as pool:
        res = pool.map(_one, jobs)
    doc = {"field": FIELD, "trials": TRIALS, "seed": SEED, "worlds": WORLDS,
           "outcomes": {w: {f"panel{i}": o for ww, i, o in res if ww == w} for w in WORLDS}}
    PANEL.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(json.dumps({"wrote": PANEL.name, "rooms": N_ROOMS, "worlds": list(WORLDS), "trials": TRIALS}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

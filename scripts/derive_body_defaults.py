"""Derive the default body-part kernels from the real motion capture in ../shared/data/mocap.

Writes fallrisk_jax/data/body_defaults.json (derived numbers, committed). The stylised BVH trial is a
loader test only and is left out of the defaults.
Usage: python scripts/derive_body_defaults.py [MOCAP_DIR]
"""
from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from fallrisk_jax.human.mocap import derive_body_model, load_trial  # noqa: E402

TRIALS = ["btk_gait_walk_100hz_mm.trc", "btk_pig_flatfoot_walk_100hz_mm.c3d",
          "cmu_07_01_walk_joints_metres.npz", "cmu_08_02_walk_joints_metres.npz"]

# de Leva (1996) segment mass fractions (men / women) and mean US adult body mass (men / women)
MASS_FRAC = {"hand": (0.0061, 0.0056), "forearm": (0.0162, 0.0138), "foot": (0.0137, 0.0129),
             "shank": (0.0433, 0.0481)}
BODY_MASS = (88.8, 76.4)


def _mass(*segs):
    return float(np.mean([sum(MASS_FRAC[s][i] for s in segs) * BODY_MASS[i] for i in (0, 1)]))


def main(argv):
    mdir = Path(argv[1]) if len(argv) > 1 else ROOT / ".." / "shared" / "data" / "mocap"
    stats = {}
    for name in TRIALS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            stats[name] = derive_body_model(load_trial(mdir / name))
    out = {"source": "derived by scripts/derive_body_defaults.py from shared/data/mocap: "
                     + ", ".join(TRIALS),
           "walking_speed": float(np.median([s.walking_speed for s in stats.values()])),
           "walking_speed_per_trial": {k: round(s.walking_speed, 3) for k, s in stats.items()}}
    masses = {"hand": (_mass("hand"), _mass("hand", "forearm")),
              "foot": (_mass("foot"), _mass("foot", "shank"))}
    for part in ("hand", "foot"):
        ps = [getattr(s, part) for s in stats.values()]
        edges = ps[0].speed_edges
        out[part] = {
            "lateral_offset": float(np.median([p.lateral_offset for p in ps])),
            "height_band": [float(np.median([p.height_band[i] for p in ps])) for i in (0, 2)],
            "height_median": float(np.median([p.height_band[1] for p in ps])),
            "speed_edges": [float(e) for e in edges],
            "speed_weights": [float(w) for w in np.mean([p.speed_weights for p in ps], axis=0)],
            "swing_weights": [float(w) for w in np.mean([p.swing_weights for p in ps], axis=0)],
            "peak_speed": float(np.median([p.peak_speed for p in ps])),
            "mass": masses[part][0],
            "effective_mass": masses[part][1],
        }
    dst = ROOT / "fallrisk_jax" / "data" / "body_defaults.json"
    dst.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({"walking_speed": out["walking_speed"],
                      **{p: {k: out[p][k] for k in ("height_band", "peak_speed", "lateral_offset", "mass")}
                         for p in ("hand", "foot")}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))

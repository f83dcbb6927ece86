"""Time one real scan from file to SceneSpec, per stage (warm: the run is repeated, the last one reported).

    python scripts/bench_scan.py [path] [--repeat 2]

Default path: ../shared/data/scans/tum_desk. The last line is one JSON object with the times (seconds).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from fallrisk_jax.io import load_input
    from fallrisk_jax.perception import perceive

    ap = argparse.ArgumentParser()
    ap.add_argument("path", nargs="?", default=str(ROOT.parent / "shared" / "data" / "scans" / "tum_desk"))
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    out = {}
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        cloud = load_input(a.path)
        t1 = time.perf_counter()
        spec, seg = perceive(cloud)
        t2 = time.perf_counter()
        out = {"input": Path(a.path).name, "points": len(cloud.points), "load_s": round(t1 - t0, 3),
               **{k: round(v, 3) for k, v in seg.timings.items()}, "file_to_spec_s": round(t2 - t0, 3),
               "objects": len(spec.objects), "supports": len(spec.info["supports"])}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

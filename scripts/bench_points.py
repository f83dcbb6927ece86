"""Peak memory and time of `fallrisk score` on a large scan: a dev scan densified to N points.

    python scripts/bench_points.py [--points 10000000] [--scan ../shared/data/oracle_dev/scans/scene_00.ply]

The scan's points are repeated with 2 mm Gaussian jitter up to N (a denser scan of the same room), written as
binary PLY in a temporary folder, and scored by the CLI in a child process (earthquake field); its peak
resident memory comes from ``getrusage(RUSAGE_CHILDREN)``. The issue's bar: 10M points within 8 GB. Last line:
one JSON object.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCAN = ROOT.parent / "shared" / "data" / "oracle_dev" / "scans" / "scene_00.ply"


def densify(scan: Path, n: int, out: Path) -> None:
    raw = scan.read_bytes()
    start = raw.index(b"end_header\n") + len(b"end_header\n")
    head = raw[:start].decode()
    if "property float x\nproperty float y\nproperty float z\nend_header" not in head:
        sys.exit(f"error: {scan}: expected a binary PLY of float x y z only (a dev scan); give --scan")
    pts = np.frombuffer(raw[start:], "<f4").reshape(-1, 3)
    rng = np.random.default_rng(0)
    reps = -(-n // len(pts))
    with open(out, "wb") as fh:
        fh.write(b"ply\nformat binary_little_endian 1.0\ncomment z up, metres\nelement vertex %d\n"
                 b"property float x\nproperty float y\nproperty float z\nend_header\n" % n)
        left = n
        for _ in range(reps):
            k = min(left, len(pts))
            fh.write((pts[:k] + rng.normal(0, 0.002, (k, 3))).astype("<f4").tobytes())
            left -= k


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000_000)
    ap.add_argument("--scan", type=Path, default=SCAN)
    a = ap.parse_args()
    if not a.scan.exists():
        print(f"error: {a.scan}: no such scan; give --scan (a dev scan from ../shared/data)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "big.ply"
        densify(a.scan, a.points, big)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "fallrisk_jax.cli", "score", str(big), "--out",
                            str(Path(tmp) / "out"), "--field", "earthquake", "--quiet"],
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            print(p.stderr[-2000:], file=sys.stderr)
            return 1
        n_obj = len(json.loads((Path(tmp) / "out" / "risk.json").read_text())["objects"])
    peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024 / 1e9  # Linux: kB
    print(f"{a.points:,} points: {wall:.1f} s wall, peak RSS {peak_gb:.2f} GB, {n_obj} objects")
    print(json.dumps({"points": a.points, "wall_s": round(wall, 2), "peak_rss_gb": round(peak_gb, 3),
                      "objects": n_obj, "within_8gb": peak_gb <= 8.0}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

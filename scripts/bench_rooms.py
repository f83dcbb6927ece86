"""Shared by the throughput and vs-simulation benchmarks: benchmark rooms and a peak-memory sampler.

Rooms are perturbed copies of the shared primitive scenes (``oracle_dev`` scenes and ``oracle_dev2`` scenes
00-09; never the validation scenes 10-15): every object moved by up to ``jitter_m`` within its support's frame
and turned by up to ``yaw_deg``, written as scene JSON files into a folder.
"""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def source_scenes(data: Path = DATA) -> list[Path]:
    dev = sorted((data / "oracle_dev" / "scenes").glob("scene_*.json"))
    dev2 = [data / "oracle_dev2" / "scenes" / f"scene_{i:02d}.json" for i in range(10)]
    files = dev + [p for p in dev2 if p.exists()]
    if not files:
        raise SystemExit(f"error: no shared scenes under {data}; put the shared data beside the repository "
                         f"(../shared/data) or pass --data")
    return files


def perturbed(doc: dict, rng: np.random.Generator, jitter_m: float, yaw_deg: float, name: str) -> dict:
    d = json.loads(json.dumps(doc))
    d["name"] = name
    for o in d.get("objects", []):
        if "at" in o:
            o["at"] = [round(float(v) + float(rng.uniform(-jitter_m, jitter_m)), 4) for v in o["at"]]
        if o.get("shape", "box") == "box":
            o["yaw_deg"] = round(float(o.get("yaw_deg", 0.0)) + float(rng.uniform(-yaw_deg, yaw_deg)), 4)
    return d


def make_rooms(n: int, folder: Path, seed: int = 0, data: Path = DATA, jitter_m: float = 0.01,
               yaw_deg: float = 5.0) -> list[Path]:
    """``n`` perturbed rooms as ``folder/room_XXX.json`` (cycling over the source scenes)."""
    from fallrisk_jax.errors import InputError
    from fallrisk_jax.scene.spec import parse_scene

    folder.mkdir(parents=True, exist_ok=True)
    src = [json.loads(p.read_text()) for p in source_scenes(data)]
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        base = src[i % len(src)]
        doc = perturbed(base, rng, jitter_m, yaw_deg, f"{base.get('name', 'room')}_p{i:03d}")
        try:
            parse_scene(doc)
        except InputError:  # a jitter pushed something off its support: keep the original placement
            doc = {**json.loads(json.dumps(base)), "name": doc["name"]}
        p = folder / f"room_{i:03d}.json"
        p.write_text(json.dumps(doc))
        out.append(p)
    return out


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


class PeakRSS:
    """Peak resident memory (MB) of this process while the ``with`` block runs (sampled every 5 ms)."""

    def __enter__(self):
        self.start = self.peak = rss_mb()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_mb())
            time.sleep(0.005)

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, rss_mb())
        return False

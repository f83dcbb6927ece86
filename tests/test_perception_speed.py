"""The perception speed-ups give the same answers as the code they replace (``scripts/bench_scan.py`` times
them): ``geometry.unique_cells`` against ``np.unique(axis=0)``, the blocked up vote against the one-matrix
vote."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fallrisk_jax.perception.geometry import unique_cells


@pytest.mark.parametrize("k", [1, 2, 3])
def test_unique_cells_matches_numpy_rows(k):
    rng = np.random.default_rng(k)
    for _ in range(30):
        q = rng.integers(-40, 40, (int(rng.integers(1, 2000)), k))
        ref = np.unique(q, axis=0, return_inverse=True, return_counts=True)
        got = unique_cells(q, return_inverse=True, return_counts=True)
        assert np.array_equal(ref[0], got[0])
        assert np.array_equal(ref[1].ravel(), got[1])
        assert np.array_equal(ref[2], got[2])
        assert np.array_equal(np.unique(q, axis=0), unique_cells(q))
        cnt = unique_cells(q, return_counts=True)[1]
        assert np.array_equal(np.unique(q, axis=0, return_counts=True)[1], cnt)


def test_unique_cells_wide_range_falls_back():
    q = np.array([[-(2 ** 40), 5], [2 ** 40, -3], [-(2 ** 40), 5], [0, 2 ** 40]], np.int64)
    ref = np.unique(q, axis=0, return_inverse=True, return_counts=True)
    got = unique_cells(q, return_inverse=True, return_counts=True)
    assert all(np.array_equal(np.ravel(a), np.ravel(b)) for a, b in zip(ref, got, strict=True))


def test_up_vote_blocked_equals_full_matrix():
    from fallrisk_jax.perception.config import PerceptionConfig
    from fallrisk_jax.perception.gravity import _estimate_up
    from fallrisk_jax.perception.io import PointCloud

    rng = np.random.default_rng(0)
    n = rng.normal(size=(6000, 3))
    n[:3500] = n[:3500] * 0.04 + [0.1, 0.05, 1.0]  # a tilted floor's normals among random ones
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pts = rng.uniform(-1, 1, (6000, 3))
    cfg = PerceptionConfig()
    up = _estimate_up(pts, n, PointCloud(pts, frame_hint="z_up"), cfg)
    # the reference: the original one-matrix vote and refinement, written out
    r = np.random.default_rng(0)
    d = n @ np.array([0.0, 0.0, 1.0])
    nn = (n * np.sign(d)[:, None])[np.abs(d) > math.cos(math.radians(cfg.up_cone_deg))]
    sub = nn[r.choice(len(nn), min(len(nn), cfg.up_samples), replace=False)]
    seeds = sub[r.choice(len(sub), min(len(sub), cfg.up_seeds), replace=False)]
    cos8 = math.cos(math.radians(cfg.up_vote_deg))
    best = seeds[int(np.argmax((np.abs(seeds @ sub.T) > cos8).sum(axis=1)))]
    for deg in (cfg.up_vote_deg, cfg.up_refine_deg):
        d = sub @ best
        m = np.abs(d) > math.cos(math.radians(deg))
        best = (sub[m] * np.sign(d[m])[:, None]).mean(axis=0)
        best /= np.linalg.norm(best)
    assert np.array_equal(up, best)
    assert up @ np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0]) > math.cos(math.radians(2))


def test_rows_lookup_matches_a_dictionary():
    from fallrisk_jax.perception.geometry import rows_lookup

    rng = np.random.default_rng(3)
    for big in (False, True):
        for _ in range(20):
            table = np.unique(rng.integers(-30, 30, (int(rng.integers(1, 400)), 2)), axis=0)
            table = table[rng.permutation(len(table))]
            q = rng.integers(-35, 35, (int(rng.integers(0, 600)), 2))
            if big:  # keys too wide for one int64: the dictionary path
                table, q = table * 2 ** 40, q * 2 ** 40
            at = {tuple(r): i for i, r in enumerate(table.tolist())}
            ref = np.array([at.get(tuple(r), -1) for r in q.tolist()], np.int64)
            assert np.array_equal(rows_lookup(q, table), ref)
    assert len(rows_lookup(np.zeros((0, 2), np.int64), table)) == 0

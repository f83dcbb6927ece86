"""Benchmark: soft primary field (forward + gradient) vs scipy exact Dijkstra for 500 pairs with backtracking.

128x128 grid, 5 rectangular obstacles, 8-connected without corner cutting, T = 0.1 (step-cost units). Ours:
``primary_field`` (soft distances from 32 stratified sources and the visit/direction field, which is the
gradient of the summed soft distances, by the flow solve), timed in the same run as scipy. Fidelity =
correlation of our estimate with the all-pairs soft field: every walkable cell a source, solved with the tight
``edge_flows`` defaults by the device flow sums (``flows.flow_sums``, plain targets; computed here in chunks,
not timed; cached under a temporary directory; ``--n 64`` for a smaller grid). Its convergence was checked
against a float64 Jacobi solve without any ordering (max |dV| 1.2e-4, flows 2.5e-6 relative, 8 sources) and
against a 100x tighter tolerance (256 sources, no change). Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse.csgraph import dijkstra

from fallrisk_jax.human import paths as P


def make_grid(n=128):
    walk = np.ones((n, n), bool)
    for a, b, c, d in [(10, 40, 20, 30), (60, 90, 50, 70), (20, 30, 80, 120), (90, 120, 10, 40),
                       (70, 100, 90, 110)]:
        walk[a * n // 128:b * n // 128, c * n // 128:d * n // 128] = False
    return walk


def scipy_pairs(walk, c, rng, n_pairs=500):
    X, Y = walk.shape
    G = P.grid_graph(c)
    cells = np.flatnonzero(walk.reshape(-1))
    s = rng.choice(cells, n_pairs)
    t = rng.choice(cells, n_pairs)
    t0 = time.perf_counter()
    us, inv = np.unique(s, return_inverse=True)
    _, pred = dijkstra(G, indices=us, return_predecessors=True)
    counts = np.zeros(X * Y)
    for i in range(n_pairs):
        row, v = pred[inv[i]], t[i]
        while v >= 0:
            counts[v] += 1
            v = row[v]
    return time.perf_counter() - t0, counts.reshape(X, Y)


def all_pairs_field(grid, T, chunk=256, n_ref=0):
    """All-pairs soft field (every walkable cell a source). n_ref > 0: a stratified proxy with ~n_ref
    block-weighted sources instead (much cheaper; reported as such)."""
    walk = np.asarray(grid.walk)
    key = f"{walk.shape[0]}_{int(walk.sum())}_{T}_{n_ref}"
    path = os.path.join(tempfile.gettempdir(), f"fallrisk_allpairs_{key}.npy")
    if os.path.exists(path):
        return np.load(path)
    c = P.direction_costs(grid.walk, grid.cost)
    if n_ref:
        cells, wts = (np.asarray(a)
                      for a in P.stratified_sources(grid.walk, jax.random.PRNGKey(12345), n_ref))
    else:
        cells = np.argwhere(walk)
        wts = np.ones(len(cells))
    tot = np.zeros(walk.shape)
    n = 0.0
    # the plain flow sums of edge_flows (same tight tolerances), summed on device per chunk: flows.flow_sums
    from fallrisk_jax.human.flows import flow_sums

    sums = jax.jit(lambda c, srcc, w: flow_sums(c, jnp.float32(T), srcc, w, jnp.ones((1, 1, 1), jnp.float32),
                                                False, 1e-4, 2e-6)[::2])
    for i in range(0, len(cells), chunk):
        s = cells[i:i + chunk]
        wgt = np.zeros(chunk, np.float32)
        wgt[:len(s)] = wts[i:i + chunk]
        if len(s) < chunk:
            s = np.concatenate([s, np.repeat(s[:1], chunk - len(s), 0)])
        vis, trips = sums(c, P._source_costs(walk.shape, jnp.asarray(s), jnp.float32), jnp.asarray(wgt))
        tot += np.asarray(vis, np.float64)
        n += float(trips)
        print(f"reference: {min(i + chunk, len(cells))}/{len(cells)} sources", file=sys.stderr, flush=True)
    out = tot / n
    np.save(path, out)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--sources", type=int, default=32)
    ap.add_argument("--T", type=float, default=0.1)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--ref-sources", type=int, default=0,
                    help="0: exact all-pairs reference (slow on 2 cores); N: stratified N-source proxy")
    args = ap.parse_args()
    walk = make_grid(args.n)
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    c = P.direction_costs(grid.walk, grid.cost)
    rng = np.random.default_rng(0)
    load0 = os.getloadavg()[0]

    # ours: forward soft distances + gradient (the visit/direction field is the gradient of summed distances)
    f = jax.jit(lambda g, k, T: P.primary_field(g, k, T=T, n_sources=args.sources, chunk=args.sources))
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    out = f(grid, key, args.T)
    jax.block_until_ready(out)
    t_first = time.perf_counter() - t0
    # interleaved repetitions (the CPU is shared: both sides see the same load), best of each
    times, t_sc = [], []
    for r in range(args.reps):
        t_sc.append(scipy_pairs(walk, c, rng)[0])
        t0 = time.perf_counter()
        out = f(grid, jax.random.PRNGKey(r + 1), args.T)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    t_ours, t_scipy = min(times), min(t_sc)

    # also: reverse mode through the field (d/dT of a weighted sum of visits), implicit VJPs at the fixed
    # points
    wv = jnp.asarray(np.random.default_rng(2).random(walk.shape), jnp.float32)
    fg = jax.jit(jax.value_and_grad(
        lambda T, k: jnp.sum(P.primary_field(grid, k, T=T, n_sources=args.sources,
                                             chunk=args.sources).visits * wv)))
    t0 = time.perf_counter()
    jax.block_until_ready(fg(jnp.float32(args.T), key))
    t_first_grad = time.perf_counter() - t0
    tg = []
    for r in range(args.reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fg(jnp.float32(args.T), jax.random.PRNGKey(r + 1)))
        tg.append(time.perf_counter() - t0)
    t_grad = min(tg)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20

    # fidelity against the all-pairs soft field
    print(json.dumps(dict(ours_s=round(t_ours, 4), scipy_500pairs_s=round(t_scipy, 4),
                          compile_s=round(t_first - t_ours, 3), ours_with_dT_backward_s=round(t_grad, 4),
                          compile_with_dT_backward_s=round(t_first_grad - t_grad, 3),
                          peak_rss_gb_ours=round(peak_gb, 3))),
          file=sys.stderr, flush=True)
    ref = all_pairs_field(grid, args.T, n_ref=args.ref_sources)
    fid = float(np.corrcoef(np.asarray(out.visits)[walk], ref[walk])[0, 1])
    _, cnt = scipy_pairs(walk, c, np.random.default_rng(1))
    fid_scipy = float(np.corrcoef(cnt[walk], ref[walk])[0, 1])
    pairs = jax.jit(lambda g, k: P.primary_field(g, k, T=args.T, estimator="pairs", n_pairs=500, chunk=100))(
        grid, key)
    fid_pairs = float(np.corrcoef(np.asarray(pairs.visits)[walk], ref[walk])[0, 1])
    res = dict(grid=f"{args.n}x{args.n}", walkable=int(walk.sum()), T=args.T, n_sources=args.sources,
               ours_s=round(t_ours, 4), scipy_500pairs_s=round(t_scipy, 4), ratio=round(t_ours / t_scipy, 3),
               fidelity_corr_allpairs=round(fid, 4),
               reference=("all-pairs" if not args.ref_sources
                          else f"stratified proxy, {args.ref_sources} sources"),
               scipy_500pairs_corr_allpairs=round(fid_scipy, 4),
               soft_500pairs_corr_allpairs=round(fid_pairs, 4),
               compile_s=round(t_first - t_ours, 3), first_call_s=round(t_first, 3),
               ours_with_dT_backward_s=round(t_grad, 4), ratio_with_dT_backward=round(t_grad / t_scipy, 3),
               compile_with_dT_backward_s=round(t_first_grad - t_grad, 3),
               peak_rss_gb_ours=round(peak_gb, 3), cpu_load_1min_start=round(load0, 2),
               cpu_load_1min=round(os.getloadavg()[0], 2), cpus=os.cpu_count(),
               backend=jax.default_backend())
    print(json.dumps(res))


if __name__ == "__main__":
    main()

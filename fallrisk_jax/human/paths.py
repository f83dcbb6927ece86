"""Primary human motion: soft-min shortest paths on an 8-connected floor grid.

Model
-----
A person walks between two walkable cells along a path drawn from the Gibbs distribution over all paths,
P(path) ~ exp(-cost(path) / T) (randomized shortest paths / soft-min Bellman-Ford / entropy-regularised value
iteration: one recursion). At T -> 0 this is the uniform mixture over all tied shortest paths.

The grid (directions, step costs, exact distances) is ``fallrisk_jax.human.grid``; the soft-min
solver and its implicit gradients are ``fallrisk_jax.human.softmin``.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from fallrisk_jax.human.flows import flow_sums
from fallrisk_jax.human.grid import (
    BIG,
    OFFSETS,
    OPPOSITE,
    _shift,
    direction_costs,
    grid_graph,
    hard_distances,
)
from fallrisk_jax.human.softmin import _lin_solve_T, _pred_weights, _soft_solve

__all__ = [
    "BIG", "OFFSETS", "FloorGrid", "VisitField", "direction_costs", "soft_distances",
    "soft_distances_from_costs", "edge_flows", "grid_graph", "hard_distances", "primary_field",
    "stratified_sources", "random_pairs",
]


class FloorGrid(NamedTuple):
    """Floor grid.

    walk: [X, Y] bool, cells a person can stand on.
    cost: [X, Y] float, per-cell cost multiplier (>= 1; 1 = plain floor).
    cell_size: float, metres per cell.
    """

    walk: jnp.ndarray
    cost: jnp.ndarray
    cell_size: float = 0.1


class VisitField(NamedTuple):
    """Primary motion field.

    visits: [X, Y] expected number of visits of each cell per trip (start and end cells included), averaged
        over trips between walkable cells of the same connected part; ``visits.sum()`` = mean number of cells
        on a trip (= mean path length in steps + 1).
    directions: [X, Y, 8] share of the walking direction at each cell over the 8 bins (bin k = 45 k degrees
        from +x toward +y), counting the step into and the step out of the cell, symmetrised (each pair is
        walked both ways, so bins k and k+4 are equal). Rows sum to 1 where visits > 0, else 0.
    n_trips: scalar, number of (weighted) trips behind the estimate.
    """

    visits: jnp.ndarray
    directions: jnp.ndarray
    n_trips: jnp.ndarray


# ----------------------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------------------
def _source_costs(shape, sources, dtype):
    X, Y = shape
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    onehot = (jnp.arange(X)[None, :, None] == sources[:, 0, None, None]) & \
             (jnp.arange(Y)[None, None, :] == sources[:, 1, None, None])
    return jnp.where(onehot, 0.0, BIG).astype(dtype)


def _soft_from_sources(c, sources, T, tol, max_rounds):
    """``(c, T, srcc, V)``: the inputs as arrays, the source term and the soft distances from ``sources``."""
    c = jnp.asarray(c)
    T = jnp.asarray(T, c.dtype)
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    V = _soft_solve(c, T, srcc, float(tol), int(max_rounds))
    return c, T, srcc, V


@partial(jax.jit, static_argnames=("tol", "max_rounds"))
def soft_distances_from_costs(c, sources, T, tol=1e-4, max_rounds=100):
    """Soft distances from per-direction costs.

    c: [8, X, Y] step costs (``direction_costs``); sources: [S, 2] int cell indices; T: scalar > 0.
    Returns V: [S, X, Y], V[s, v] = -T log sum_{paths s->v} exp(-cost / T) (cell units); unreachable
    cells hold values >= BIG / 2 and get zero gradient. Differentiable in c and T (implicit, at the fixed
    point). Jit- and vmap-compatible.
    """
    return _soft_from_sources(c, sources, T, tol, max_rounds)[3]


def soft_distances(grid: FloorGrid, sources, T, tol=1e-4, max_rounds=100):
    """Soft distances on ``grid`` from ``sources`` ([S, 2] int). Returns [S, X, Y] in cell-cost units."""
    return soft_distances_from_costs(direction_costs(grid.walk, grid.cost), sources, T, tol, max_rounds)


def _flows(c, sources, T, targets, tol, lin_rtol, half=False):
    """(visits, inflow, V, g) as in ``edge_flows``; half=True: targets weighted g_t = 1 / V_s(t) (t != s), for
    the half-trip estimator of ``primary_field``."""
    c, T, srcc, V = _soft_from_sources(c, sources, T, tol, 100)
    reach = V < BIG / 2
    if half:
        ok = reach & (srcc > 0) & (V > 0)
        g = jnp.where(ok, 1.0 / jnp.where(ok, V, 1.0), 0.0)
    elif targets is None:
        g = reach.astype(c.dtype)
    else:
        g = jnp.where(reach, targets, 0.0).astype(c.dtype)
    P = _pred_weights(V, c, T, srcc)
    lam = _lin_solve_T(P, g, float(lin_rtol))
    return lam, jnp.moveaxis(P * lam[None], 0, 1), V, g


@partial(jax.jit, static_argnames=("tol", "lin_rtol"))
def edge_flows(c, sources, T, targets=None, tol=1e-4, lin_rtol=2e-6):
    """Expected traversals of each step, summed over the trips from each source to its targets.

    c: [8, X, Y]; sources: [S, 2]; targets: [S, X, Y] weights of the targets (default: every reachable cell).
    Returns (visits [S, X, Y], inflow [S, 8, X, Y], V [S, X, Y], g [S, X, Y]): inflow[s, k, v] = expected
    number of steps into v along d_k; visits = expected visits (= d sum_t g_t V_s(t) / d source-term, i.e.
    the flow through each cell). Equal to the gradient of sum_t g_t V_s(t) w.r.t. c (tested); fully
    differentiable in c and T.
    """
    return _flows(c, sources, T, targets, tol, lin_rtol)


def _mix32(h):
    """A 32-bit integer finaliser (``lowbias32``: xor-shift-multiply, full avalanche) on uint32 arrays."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x7FEB352D)
    h = h ^ (h >> 15)
    h = h * jnp.uint32(0x846CA68B)
    return h ^ (h >> 16)


def _cell_gumbel(key, X, Y):
    """[X, Y] Gumbel noise keyed by each cell's coordinates: a counter-based hash of (key, x, y) (``_mix32``
    chained over the key's two words and the coordinates), so a cell's noise does not depend on the grid's
    size and a room padded for a batch draws the same numbers. A few integer ops a cell: it compiles in a
    fraction of the per-cell threefry (``fold_in`` twice a cell) it replaces, which took ~2 s of every
    human-field compile."""
    kd = key
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        kd = jax.random.key_data(key)
    kd = jnp.asarray(kd).astype(jnp.uint32).reshape(-1)
    h0 = _mix32(kd[0] ^ _mix32(kd[-1] + jnp.uint32(0x9E3779B9)))
    x = jnp.arange(X, dtype=jnp.uint32)[:, None]
    y = jnp.arange(Y, dtype=jnp.uint32)[None, :]
    h = _mix32(_mix32(h0 ^ x) + jnp.uint32(0x85EBCA6B) ^ y)
    u = ((h >> 8).astype(jnp.float32) + 0.5) * (1.0 / (1 << 24))        # in (0, 1), 24 random bits
    return -jnp.log(-jnp.log(u))


def _extent(any_line):
    """(first index, count) of the True span of a 1-D mask (0, len) when empty."""
    n = any_line.shape[0]
    lo = jnp.argmax(any_line)
    hi = n - 1 - jnp.argmax(any_line[::-1])
    ok = jnp.any(any_line)
    return jnp.where(ok, lo, 0), jnp.where(ok, hi - lo + 1, n)


def stratified_sources(walk, key, n_sources):
    """One random walkable cell per block of a ~sqrt(n) x sqrt(n) partition of the walkable cells' bounding
    box (jittable).

    Returns (sources [n_sources, 2] int, weights [n_sources] = walkable cells in each block; 0 for empty
    blocks and for the slots beyond the kx * ky <= n_sources blocks). Weighting each source by its block's
    size keeps the all-pairs average unbiased with less variance than plain random sources. The blocks
    (kx x ky, kx from the box's aspect ratio) and the per-cell noise (``_cell_gumbel``) depend only on the
    walkable cells and their coordinates, not on the grid's size: the same room alone or padded with blocked
    cells for a batch gets the same sources.
    """
    walk = jnp.asarray(walk).astype(bool)
    X, Y = walk.shape
    n = int(n_sources)
    x0, nx = _extent(jnp.any(walk, axis=1))
    y0, ny = _extent(jnp.any(walk, axis=0))
    kx = jnp.clip(jnp.round(jnp.sqrt(n * nx / ny)), 1, n).astype(jnp.int32)
    ky = jnp.maximum(n // kx, 1)
    bx = ((jnp.arange(X) - x0) * kx) // nx
    by = ((jnp.arange(Y) - y0) * ky) // ny
    block = jnp.where(walk, bx[:, None] * ky + by[None, :], -1).reshape(-1)   # -1: not walkable
    score = jnp.where(block >= 0, _cell_gumbel(key, X, Y).reshape(-1), -jnp.inf)
    # per block: the first cell of the highest score (segment reductions over the cells, O(X Y), instead of
    # an [n, X Y] membership table; -1 and the blocks past n fall outside the segments and are dropped)
    seg = jnp.where(block >= 0, block, n)
    top = jax.ops.segment_max(score, seg, num_segments=n + 1)[:n]
    cells = jnp.arange(X * Y, dtype=jnp.int32)
    first = jnp.where((seg < n) & (score == top[jnp.minimum(seg, n - 1)]), cells, X * Y)
    idx = jax.ops.segment_min(first, seg, num_segments=n + 1)[:n]
    weights = jax.ops.segment_sum(jnp.ones_like(seg), seg, num_segments=n + 1)[:n]
    idx = jnp.where(weights > 0, idx, 0)                             # an empty block: cell 0, weight 0
    return jnp.stack([idx // Y, idx % Y], axis=1), weights


def random_pairs(walk, key, n_pairs):
    """n_pairs random (source, target) walkable cells (the paper's scheme). Returns ([P, 2], [P, 2])."""
    walk = jnp.asarray(walk).astype(bool)
    X, Y = walk.shape
    p = walk.reshape(-1) / jnp.sum(walk)
    k1, k2 = jax.random.split(key)
    s = jax.random.choice(k1, X * Y, (n_pairs,), p=p)
    t = jax.random.choice(k2, X * Y, (n_pairs,), p=p)
    return jnp.stack([s // Y, s % Y], 1), jnp.stack([t // Y, t % Y], 1)


def _field_from_flows(visits_sum, inflow_sum, n_trips):
    """Normalise summed visits [X,Y] and inflows [8,X,Y] into a VisitField."""
    n = jnp.maximum(n_trips, 1e-30)
    visits = visits_sum / n
    inflow = inflow_sum / n
    outflow = jnp.stack([_shift(inflow[k], -OFFSETS[k], 0.0) for k in range(8)])
    flow = inflow + outflow
    flow = 0.5 * (flow + flow[OPPOSITE])
    tot = jnp.sum(flow, axis=0, keepdims=True)
    dirs = jnp.where(tot > 0, flow / jnp.where(tot > 0, tot, 1.0), 0.0)
    return VisitField(visits, jnp.moveaxis(dirs, 0, -1), n_trips)


def _half_trip_sums(c, sources, w, T, tol, lin_rtol):
    """Weighted sums (visits [X, Y], inflows [8, X, Y], trips) of the half-trip estimator over ``sources``.

    A trip s -> t counts its visit of v with weight 2 h, h = V_s(v) / V_s(t) (the trip's progress at v; 0 at
    s, 1 at t): one flow solve per source with target weights 1 / V_s(t), times 2 V_s(v). Summed over all
    ordered pairs this is the plain all-pairs field, because h(s, t, v) + h(t, s, v) = (V_s(v) + V_t(v)) /
    V_st = 1 on the paths (up to -T log n_st(v) / V_st: a bias of 0.15% rms at T = 0.1 and 0.5% at T = 0.3 on
    a 48x48 grid, up to 0.7% on a 12x14 room's short trips; measured against all sources), and it drops the
    1/r flow spike around each sampled source that dominates the variance of the plain estimator (128x128
    benchmark: corr 0.99 with the all-pairs field at 50 sources instead of 0.94). The s -> s trips add one
    visit at s. Steps are weighted by the mean of V_s at their two ends.
    """
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    c = jnp.asarray(c)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    return flow_sums(c, jnp.asarray(T, c.dtype), srcc, jnp.asarray(w, c.dtype), jnp.zeros((1, 1, 1), c.dtype),
                     True, float(tol), float(lin_rtol))


@partial(jax.jit, static_argnames=("n_sources", "estimator", "n_pairs", "chunk", "tol", "lin_rtol"))
def primary_field(grid: FloorGrid, key, T=0.1, n_sources=64, estimator="sources", n_pairs=500,
                  chunk=64, tol=1e-3, lin_rtol=1e-4):
    """Primary motion field (expected visits and walking directions per cell).

    estimator='sources': ~n_sources stratified random sources x all reachable targets, each source weighted by
        its block's walkable cells, each trip's visits weighted by twice its progress (half-trip estimator,
        ``_half_trip_sums``; one solve per source serves all its targets; 32 sources beat the paper's 500
        pairs by far). estimator='pairs': the paper's n_pairs random pairs (one solve per pair, plain counts).
    tol / lin_rtol: convergence of the soft distances (absolute, cell-cost units) and of the flow solves
    (relative); the defaults are ample for a sampled estimate (edge_flows defaults are tighter).
    Sources are processed in chunks of ``chunk`` (lax.map). Differentiable in T and grid.cost; jittable
    with ``estimator``, ``n_sources``, ``n_pairs``, ``chunk`` static.
    Returns VisitField (see its docstring for normalisation).
    """
    c = direction_costs(grid.walk, grid.cost)
    X, Y = c.shape[1:]
    if estimator == "sources":
        src, wts = stratified_sources(grid.walk, key, n_sources)
        tgt = None
    elif estimator == "pairs":
        src, t = random_pairs(grid.walk, key, n_pairs)
        wts = jnp.ones(src.shape[0], jnp.int32)
        tgt = ((jnp.arange(X)[None, :, None] == t[:, 0, None, None])
               & (jnp.arange(Y)[None, None, :] == t[:, 1, None, None])).astype(c.dtype)
    else:
        raise ValueError(f"unknown estimator {estimator!r}: use 'sources' or 'pairs'")
    wts = wts.astype(c.dtype)
    S = src.shape[0]
    chunk = min(int(chunk), S)          # fewer sources than a chunk: no zero-weight padding sources to solve
    nb = -(-S // chunk)
    pad = nb * chunk - S
    src_p = jnp.concatenate([src, jnp.repeat(src[:1], pad, 0)]).reshape(nb, chunk, 2)
    w_p = jnp.concatenate([wts, jnp.zeros(pad, wts.dtype)]).reshape(nb, chunk)
    if tgt is None:
        t_p = jnp.zeros((nb, chunk, 1, 1), c.dtype)
    else:
        t_p = jnp.concatenate([tgt, jnp.zeros((pad, X, Y), c.dtype)]).reshape(nb, chunk, X, Y)

    def one(args):
        s, w, tt = args
        if tgt is None:
            return _half_trip_sums(c, s, w, T, tol, lin_rtol)
        return flow_sums(c, jnp.asarray(T, c.dtype), _source_costs((X, Y), s, c.dtype), w, tt, False,
                         float(tol), float(lin_rtol))

    vs, fs, ns = lax.map(one, (src_p, w_p, t_p))
    return _field_from_flows(vs.sum(0), fs.sum(0), ns.sum())

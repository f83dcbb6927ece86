"""Primary human motion: soft-min shortest paths on an 8-connected floor grid.

Model
-----
A person walks between two walkable cells along a path drawn from the Gibbs distribution over all paths,
P(path) ~ exp(-cost(path) / T) (randomized shortest paths / soft-min Bellman-Ford / entropy-regularised value
iteration: one recursion). At T -> 0 this is the uniform mixture over all tied shortest paths.

Grid conventions
----------------
* Arrays are ``[X, Y]`` (a batch of sources adds a leading ``S``).
* 8 directions ``k = 0..7`` at ``45 k`` degrees from +x toward +y, offsets ``OFFSETS[k]``.
* A step u -> v = u + d_k costs ``step_len_k * (cost[u] + cost[v]) / 2`` with step_len 1 or sqrt(2), in
  *cell* units (multiply by ``cell_size`` for metres). T is in the same units (one straight step on cost 1
  costs 1). No corner cutting: a diagonal step needs both orthogonal neighbours walkable. Blocked steps cost
  ``BIG`` (finite, so everything stays NaN-free).
* The walk sum diverges for T above ~0.5 (in step-cost units); use T <= 0.3.

Numerics
--------
Soft distances are solved in log space by alternating line sweeps (+x, -x, +y, -y): each sweep is a
``lax.scan`` over lines in which the three steps coming from the previous line use *fresh* values (a
Gauss-Seidel / fast-sweeping splitting), so a few rounds converge where Jacobi needs ~hop-diameter sweeps.
Gradients never go through the iterations: ``soft_distances`` has a custom VJP at the fixed point (one
linear adjoint solve with the soft-min policy), and the expected-visit flow is a linear solve with its own
custom VJP, so ``primary_field`` is itself differentiable in ``T`` and ``grid.cost``.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

BIG = 1.0e6
OFFSETS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=int)
STEP_LEN = np.where(np.abs(OFFSETS).sum(1) == 2, np.sqrt(2.0), 1.0)
OPPOSITE = (np.arange(8) + 4) % 8

__all__ = [
    "BIG", "OFFSETS", "FloorGrid", "VisitField", "direction_costs", "soft_distances", "soft_distances_from_costs",
    "edge_flows", "primary_field", "stratified_sources", "random_pairs",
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
# array helpers
# ----------------------------------------------------------------------------------------------------------
def _shift(a, d, fill):
    """b[..., x, y] = a[..., x - dx, y - dy], out-of-grid -> fill (shifted slices of a padded array)."""
    dx, dy = int(d[0]), int(d[1])
    X, Y = a.shape[-2:]
    pad = [(0, 0)] * (a.ndim - 2) + [(max(dx, 0), max(-dx, 0)), (max(dy, 0), max(-dy, 0))]
    ap = jnp.pad(a, pad, constant_values=fill)
    sx, sy = max(-dx, 0), max(-dy, 0)
    return ap[..., sx:sx + X, sy:sy + Y]


def _shift_last(a, dy, fill):
    """b[..., y] = a[..., y - dy] for a 1-D line."""
    Y = a.shape[-1]
    pad = [(0, 0)] * (a.ndim - 1) + [(max(dy, 0), max(-dy, 0))]
    ap = jnp.pad(a, pad, constant_values=fill)
    s = max(-dy, 0)
    return ap[..., s:s + Y]


def _softmin(a, T, axis):
    """-T log sum exp(-a / T) along axis with a stop-gradient min shift (NaN-free with BIG entries)."""
    m = lax.stop_gradient(jnp.min(a, axis=axis, keepdims=True))
    s = jnp.sum(jnp.exp(-(a - m) / T), axis=axis, keepdims=True)
    return jnp.squeeze(m - T * jnp.log(s), axis=axis)


def _softmin_list(terms, T):
    """Elementwise soft-min of a list of equally shaped arrays (fuses into one loop; much faster on CPU
    than stacking and reducing along an axis)."""
    m = terms[0]
    for a in terms[1:]:
        m = jnp.minimum(m, a)
    m = lax.stop_gradient(m)
    s = jnp.exp((m - terms[0]) / T)
    for a in terms[1:]:
        s = s + jnp.exp((m - a) / T)
    return m - T * jnp.log(s)


def _shifted_all(a, fill, ks=range(8)):
    """[a(v - d_k) for k in ks], padding once (out-of-grid -> fill)."""
    X, Y = a.shape[-2:]
    ap = jnp.pad(a, [(0, 0)] * (a.ndim - 2) + [(1, 1), (1, 1)], constant_values=fill)
    return [ap[..., 1 - OFFSETS[k][0]:1 - OFFSETS[k][0] + X, 1 - OFFSETS[k][1]:1 - OFFSETS[k][1] + Y] for k in ks]


_FRESH = (0, 1, 7)          # in the canonical (+x) orientation: steps coming from column x-1
_STALE = (2, 3, 4, 5, 6)


# ----------------------------------------------------------------------------------------------------------
# costs
# ----------------------------------------------------------------------------------------------------------
def direction_costs(walk, cost):
    """Per-direction step costs.

    walk: [X, Y] bool; cost: [X, Y] float. Returns c: [8, X, Y], c[k, v] = cost of the step arriving at v
    along OFFSETS[k] (from u = v - d_k); BIG when blocked (u or v not walkable, outside, or corner cut).
    Differentiable in ``cost``.
    """
    w = jnp.asarray(walk).astype(bool)
    cost = jnp.asarray(cost)
    cw = jnp.where(w, cost, 1.0)
    out = []
    for k, (dx, dy) in enumerate(OFFSETS):
        ok = w & _shift(w, (dx, dy), False)
        if dx != 0 and dy != 0:
            ok = ok & _shift(w, (dx, 0), False) & _shift(w, (0, dy), False)
        ck = STEP_LEN[k] * 0.5 * (_shift(cw, (dx, dy), 1.0) + cw)
        out.append(jnp.where(ok, ck, BIG))
    return jnp.stack(out).astype(cost.dtype)


# ----------------------------------------------------------------------------------------------------------
# nonlinear soft Bellman solve
# ----------------------------------------------------------------------------------------------------------
def _terms(V, c, srcc):
    """[source term] + [V(v - d_k) + c_k(v) for k], each [S, X, Y]."""
    sh = _shifted_all(V, BIG)
    return [srcc] + [sh[k] + c[k] for k in range(8)]


def _jacobi(V, c, T, srcc):
    """One Jacobi soft Bellman step F(V) (used for the fixed-point VJP and as a reference)."""
    return _softmin_list(_terms(V, c, srcc), T)


def _soft_sweep_px(V, c, srcc, T):
    """One +x line sweep. V, srcc: [S, X, Y]; c: [8, X, Y] (canonical orientation)."""
    sh = _shifted_all(V, BIG, _STALE)
    R = _softmin_list([srcc] + [s + c[k] for s, k in zip(sh, _STALE)], T)      # [S, X, Y]
    cf = jnp.moveaxis(c[np.array(_FRESH)], 1, 0)[:, :, None, :]                 # [X, 3, 1, Y]

    def step(prev, xs):
        r, cc = xs                                                               # r [S, Y], cc [3, 1, Y]
        pp = jnp.pad(prev, ((0, 0), (1, 1)), constant_values=BIG)
        new = _softmin_list([r, prev + cc[0], pp[:, :-2] + cc[1], pp[:, 2:] + cc[2]], T)
        return new, new

    init = jnp.full(V.shape[:1] + V.shape[2:], BIG, V.dtype)
    _, cols = lax.scan(step, init, (jnp.moveaxis(R, 1, 0), cf))
    return jnp.moveaxis(cols, 0, 1)


def _rot_frames(a, chan_axis=None):
    """Stack the 4 rotated frames of a (square) [..., N, N] array: frame r = rot90(a, r) with the direction
    channels (axis chan_axis) permuted so that channel j of frame r is direction j in that frame."""
    out = []
    for r in range(4):
        b = a
        if chan_axis is not None:
            b = jnp.take(b, (np.arange(8) - 2 * r) % 8, axis=chan_axis)
        out.append(jnp.rot90(b, r, axes=(-2, -1)))
    return jnp.stack(out)


def _soft_round(V, cs, ss, T):
    """One round of 4 line sweeps (+x, +y, -x, -y): sweep, then rotate the frame by 90 degrees."""
    def body(r, V):
        return jnp.rot90(_soft_sweep_px(V, cs[r], ss[r], T), 1, axes=(-2, -1))
    return lax.fori_loop(0, 4, body, V)


def _square(a, fill):
    X, Y = a.shape[-2:]
    N = max(X, Y)
    return jnp.pad(a, [(0, 0)] * (a.ndim - 2) + [(0, N - X), (0, N - Y)], constant_values=fill)


def _soft_fixed_point(c, T, srcc, tol, max_rounds):
    X, Y = c.shape[-2:]
    cs = _rot_frames(_square(c, BIG), chan_axis=0)
    ss = _rot_frames(_square(srcc, BIG))
    V0 = jnp.where(ss[0] < BIG / 2, ss[0], BIG).astype(c.dtype)

    def cond(st):
        it, _, err = st
        return (it < max_rounds) & (err > tol)

    def body(st):
        it, V, _ = st
        Vn = _soft_round(V, cs, ss, T)
        err = jnp.max(jnp.where(Vn < BIG / 2, jnp.abs(Vn - V), 0.0))
        return it + 1, Vn, err

    it, V, err = lax.while_loop(cond, body, (jnp.int32(0), V0, jnp.asarray(jnp.inf, c.dtype)))
    return V[..., :X, :Y], it


def _pred_weights(V, c, T, srcc):
    """Soft-min policy P[k, s, v] = weight of the predecessor v - d_k in V(v); zero off the reachable set.

    Returns [8, S, X, Y]. Differentiable in V, c, T. With the source term, weights sum to 1 on reachable cells.
    """
    terms = _terms(V, c, srcc)
    m = terms[0]
    for a in terms[1:]:
        m = jnp.minimum(m, a)
    m = lax.stop_gradient(m)
    e = [jnp.exp((m - a) / T) for a in terms]
    s = e[0]
    for x in e[1:]:
        s = s + x
    reach = V < BIG / 2
    inv = jnp.where(reach, 1.0 / s, 0.0)
    return jnp.stack([x * inv for x in e[1:]])


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _soft_solve(c, T, srcc, tol, max_rounds):
    return _soft_fixed_point(c, T, srcc, tol, max_rounds)[0]


def _soft_solve_fwd(c, T, srcc, tol, max_rounds):
    V = _soft_fixed_point(c, T, srcc, tol, max_rounds)[0]
    return V, (V, c, T, srcc)


def _soft_solve_bwd(tol, max_rounds, res, Vbar):
    V, c, T, srcc = res
    P = _pred_weights(V, c, T, srcc)
    Vbar = jnp.where(V < BIG / 2, Vbar, 0.0)
    lam = _lin_solve_T(P, Vbar)
    _, vjp = jax.vjp(lambda c_, T_: _jacobi(V, c_, T_, srcc), c, T)
    cbar, Tbar = vjp(lam)
    return cbar, Tbar, jnp.zeros_like(srcc)


_soft_solve.defvjp(_soft_solve_fwd, _soft_solve_bwd)


# ----------------------------------------------------------------------------------------------------------
# linear solves mu = h + P mu, (P mu)(v) = sum_k P_k(v) mu(v - d_k);  P: [8, S, X, Y]
# ----------------------------------------------------------------------------------------------------------
def _lin_sweep_px(mu, P, h):
    sh = _shifted_all(mu, 0.0, _STALE)
    stale = h
    for s, k in zip(sh, _STALE):
        stale = stale + P[k] * s
    Pf = jnp.moveaxis(P[np.array(_FRESH)], 2, 0)                 # [X, 3, S, Y]

    def step(prev, xs):
        r, pp = xs
        pd = jnp.pad(prev, ((0, 0), (1, 1)))
        new = r + pp[0] * prev + pp[1] * pd[:, :-2] + pp[2] * pd[:, 2:]
        return new, new

    init = jnp.zeros(mu.shape[:1] + mu.shape[2:], mu.dtype)
    _, cols = lax.scan(step, init, (jnp.moveaxis(stale, 1, 0), Pf))
    return jnp.moveaxis(cols, 0, 1)


def _lin_iterate(P, h, rtol=2e-6, max_rounds=200):
    X, Y = h.shape[-2:]
    Ps = _rot_frames(_square(P, 0.0), chan_axis=0)
    hs = _rot_frames(_square(h, 0.0))

    def rnd(mu):
        def body(r, mu):
            return jnp.rot90(_lin_sweep_px(mu, Ps[r], hs[r]), 1, axes=(-2, -1))
        return lax.fori_loop(0, 4, body, mu)

    def cond(st):
        it, _, err = st
        return (it < max_rounds) & (err > rtol)

    def body(st):
        it, mu, _ = st
        mn = rnd(mu)
        scale = jnp.maximum(jnp.max(jnp.abs(mn)), 1e-30)
        err = jnp.max(jnp.abs(mn - mu)) / scale
        return it + 1, mn, err

    _, mu, _ = lax.while_loop(cond, body, (jnp.int32(0), jnp.zeros_like(hs[0]), jnp.asarray(jnp.inf, h.dtype)))
    return mu[..., :X, :Y]


def _transpose_weights(P):
    """Q with (Q mu)(u) = (P^T mu)(u): Q_j(u) = P_k(u + d_k), j = opposite(k)."""
    return jnp.stack([_shift(P[OPPOSITE[j]], -OFFSETS[OPPOSITE[j]], 0.0) for j in range(8)])


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _lin_solve(P, h, rtol=2e-6):
    return _lin_iterate(P, h, rtol)


def _lin_solve_fwd(P, h, rtol=2e-6):
    mu = _lin_iterate(P, h, rtol)
    return mu, (P, mu)


def _lin_solve_bwd(rtol, res, mubar):
    P, mu = res
    nu = _lin_iterate(_transpose_weights(P), mubar, rtol)
    sh = _shifted_all(mu, 0.0)
    Pbar = jnp.stack([nu * sh[k] for k in range(8)])
    return Pbar, nu


_lin_solve.defvjp(_lin_solve_fwd, _lin_solve_bwd)


def _lin_solve_T(P, g, rtol=2e-6):
    """lam = g + P^T lam (reverse flow from targets toward the source)."""
    return _lin_solve(_transpose_weights(P), g, rtol)


# ----------------------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------------------
def _source_costs(shape, sources, dtype):
    X, Y = shape
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    onehot = (jnp.arange(X)[None, :, None] == sources[:, 0, None, None]) & \
             (jnp.arange(Y)[None, None, :] == sources[:, 1, None, None])
    return jnp.where(onehot, 0.0, BIG).astype(dtype)


@partial(jax.jit, static_argnames=("tol", "max_rounds"))
def soft_distances_from_costs(c, sources, T, tol=1e-4, max_rounds=100):
    """Soft distances from per-direction costs.

    c: [8, X, Y] step costs (``direction_costs``); sources: [S, 2] int cell indices; T: scalar > 0.
    Returns V: [S, X, Y], V[s, v] = -T log sum_{paths s->v} exp(-cost / T) (cell units); unreachable
    cells hold values >= BIG / 2 and get zero gradient. Differentiable in c and T (implicit, at the fixed
    point). Jit- and vmap-compatible.
    """
    c = jnp.asarray(c)
    T = jnp.asarray(T, c.dtype)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    return _soft_solve(c, T, srcc, float(tol), int(max_rounds))


def soft_distances(grid: FloorGrid, sources, T, tol=1e-4, max_rounds=100):
    """Soft distances on ``grid`` from ``sources`` ([S, 2] int). Returns [S, X, Y] in cell-cost units."""
    return soft_distances_from_costs(direction_costs(grid.walk, grid.cost), sources, T, tol, max_rounds)


@partial(jax.jit, static_argnames=("tol", "lin_rtol"))
def edge_flows(c, sources, T, targets=None, tol=1e-4, lin_rtol=2e-6):
    """Expected traversals of each step, summed over the trips from each source to its targets.

    c: [8, X, Y]; sources: [S, 2]; targets: [S, X, Y] weights of the targets (default: every reachable cell).
    Returns (visits [S, X, Y], inflow [S, 8, X, Y], V [S, X, Y], g [S, X, Y]): inflow[s, k, v] = expected
    number of steps into v along d_k; visits = expected visits (= d sum_t g_t V_s(t) / d source-term, i.e.
    the flow through each cell). Equal to the gradient of sum_t g_t V_s(t) w.r.t. c (tested); fully
    differentiable in c and T.
    """
    c = jnp.asarray(c)
    T = jnp.asarray(T, c.dtype)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    V = _soft_solve(c, T, srcc, float(tol), 100)
    reach = V < BIG / 2
    g = reach.astype(c.dtype) if targets is None else jnp.where(reach, targets, 0.0).astype(c.dtype)
    P = _pred_weights(V, c, T, srcc)
    lam = _lin_solve_T(P, g, float(lin_rtol))
    return lam, jnp.moveaxis(P * lam[None], 0, 1), V, g


def stratified_sources(walk, key, n_sources):
    """One random walkable cell per block of a ~sqrt(n) x sqrt(n) partition of the grid (jittable).

    Returns (sources [B, 2] int, weights [B] = walkable cells in each block; 0 for empty blocks).
    Weighting each source by its block's size keeps the all-pairs average unbiased with less variance
    than plain random sources.
    """
    walk = jnp.asarray(walk).astype(bool)
    X, Y = walk.shape
    kx = max(1, int(round(np.sqrt(n_sources * X / Y))))
    ky = max(1, int(round(n_sources / kx)))
    bx = (jnp.arange(X) * kx) // X
    by = (jnp.arange(Y) * ky) // Y
    block = (bx[:, None] * ky + by[None, :]).reshape(-1)
    score = jnp.where(walk.reshape(-1), jax.random.gumbel(key, (X * Y,)), -jnp.inf)
    B = kx * ky
    member = block[None, :] == jnp.arange(B)[:, None]               # [B, N]
    idx = jnp.argmax(jnp.where(member, score[None, :], -jnp.inf), axis=1)
    weights = jnp.sum(member & walk.reshape(-1)[None, :], axis=1)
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


@partial(jax.jit, static_argnames=("n_sources", "estimator", "n_pairs", "chunk", "tol", "lin_rtol"))
def primary_field(grid: FloorGrid, key, T=0.1, n_sources=64, estimator="sources", n_pairs=500,
                  chunk=64, tol=1e-3, lin_rtol=1e-4):
    """Primary motion field (expected visits and walking directions per cell).

    estimator='sources': ~n_sources stratified random sources x all reachable targets, each source weighted
        by its block's walkable cells (one solve per source serves all its targets; 64 sources beat the
        paper's 500 pairs). estimator='pairs': the paper's n_pairs random pairs (one solve per pair).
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
        lam, inflow, _, g = edge_flows(c, s, T, None if tgt is None else tt, tol, lin_rtol)
        return (jnp.einsum("s,sxy->xy", w, lam), jnp.einsum("s,skxy->kxy", w, inflow),
                jnp.sum(w * jnp.sum(g, axis=(1, 2))))

    vs, fs, ns = lax.map(one, (src_p, w_p, t_p))
    return _field_from_flows(vs.sum(0), fs.sum(0), ns.sum())

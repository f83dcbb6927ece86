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
Soft distances are solved in log space by Gauss-Seidel passes in the exact (hard) distance order from each
source (scipy Dijkstra on the host via ``pure_callback``, no gradient; cells of one distance bucket are updated
together, vectorised over all sources), repeated until the max change drops below ``tol``; the flow solves use
the same schedule (reverse order for the flow toward the source). The order only sets the speed, not the fixed
point of the full all-paths recursion.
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


# ----------------------------------------------------------------------------------------------------------
# ordered Gauss-Seidel schedule (exact hard-distance order, from scipy on the host)
# ----------------------------------------------------------------------------------------------------------
# Layout: V for S sources lives in one flat vector over the *padded* grid [S, X + 2, Y + 2] (a blocked border,
# so every neighbour index is in range) followed by W dummy slots. Entry e = s * Np + (x + 1) * Yp + (y + 1).
# The schedule lists the reachable (source, cell) entries sorted by floor(D / delta), D the exact (hard)
# distance, delta just below the smallest step cost: a tight step u -> v has D(v) - D(u) = c >= delta, so it
# always goes from an earlier bucket to a later one. A pass updates the buckets in order, in windows of W
# entries (a window may run into the next bucket: harmless, those entries are recomputed in their own
# window). One pass is then exact up to the non-tight steps between cells of one bucket and the "backward"
# steps, whose weights are ~exp(-slack / T); the following passes pick those up (Gauss-Seidel in a good order),
# so 2-4 passes reach the fixed point of the full all-paths recursion. The order only affects speed, never the
# fixed point, so it is computed without gradient.

def _window(n_entries):
    """Static window width (entries updated per sequential step)."""
    return int(min(4096, max(128, 1 << int(np.ceil(np.log2(max(1, n_entries // 256)))))))


def grid_graph(c):
    """Host: direction costs ``c [8, X, Y]`` (``direction_costs``) -> scipy CSR graph over cells ``x * Y + y``
    (blocked steps, cost >= BIG / 2, left out). Used for the exact ordering and by the benchmark's Dijkstra."""
    from scipy.sparse import csr_matrix

    c = np.asarray(c, np.float64)
    _, X, Y = c.shape
    rows, cols, w = [], [], []
    for k, (dx, dy) in enumerate(OFFSETS):
        vx, vy = np.nonzero(c[k] < BIG / 2)
        rows.append((vx - dx) * Y + vy - dy)
        cols.append(vx * Y + vy)
        w.append(c[k][vx, vy])
    N = X * Y
    return csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))


def _schedule_host(c, sources, W):
    from scipy.sparse.csgraph import dijkstra
    c = np.asarray(c, np.float64)
    sources = np.asarray(sources).reshape(-1, 2).astype(np.int64)
    _, X, Y = c.shape
    S, N = sources.shape[0], X * Y
    Yp = Y + 2
    Np = (X + 2) * Yp
    G = grid_graph(c)
    w = G.data
    sx = np.clip(sources[:, 0], 0, X - 1)
    sy = np.clip(sources[:, 1], 0, Y - 1)
    D = dijkstra(G, indices=sx * Y + sy, min_only=False).reshape(S, N)
    delta = 0.999 * (w.min() if w.size else 1.0)
    reach = np.isfinite(D)
    si, cell = np.nonzero(reach)
    b = np.floor(D[si, cell] / delta)
    b = b.astype(np.uint16 if b.size and b.max() < 65535 else np.int64)
    order = np.argsort(b, kind="stable")                        # radix sort for uint16
    b = b[order]
    e = si[order] * Np + (cell[order] // Y + 1) * Yp + cell[order] % Y + 1
    L = e.size
    idx = S * Np + (np.arange(S * N + W) % W)
    idx[:L] = e
    # window starts: every bucket starts a window, buckets larger than W are split
    first = np.flatnonzero(np.r_[True, b[1:] != b[:-1]]) if L else np.zeros(0, np.int64)
    sizes = np.diff(np.r_[first, L])
    nw = -(-sizes // W)
    starts = np.repeat(first, nw) + W * (np.arange(nw.sum()) - np.repeat(np.cumsum(nw) - nw, nw))
    st = np.zeros(S * N + 1, np.int32)
    st[:starts.size] = starts
    return idx.astype(np.int32), st, np.int32(starts.size)


def _schedule(c, sources):
    """(idx, starts, n_windows) for the ordered passes (window width = len(idx) - S X Y); no gradient."""
    c = lax.stop_gradient(c)
    S = sources.shape[0]
    _, X, Y = c.shape
    W = _window(S * X * Y)
    shapes = (jax.ShapeDtypeStruct((S * X * Y + W,), jnp.int32), jax.ShapeDtypeStruct((S * X * Y + 1,), jnp.int32),
              jax.ShapeDtypeStruct((), jnp.int32))
    idx, st, K = jax.pure_callback(partial(_schedule_host, W=W), shapes, c, sources, vmap_method="sequential")
    return idx, st, K


def _flat_pad(a, fill, W):
    """[..., S, X, Y] -> [..., S * (X + 2) * (Y + 2) + W] (padded border and W dummy slots hold fill)."""
    ap = jnp.pad(a, [(0, 0)] * (a.ndim - 2) + [(1, 1), (1, 1)], constant_values=fill)
    ap = ap.reshape(a.shape[:-3] + (-1,))
    return jnp.pad(ap, [(0, 0)] * (ap.ndim - 1) + [(0, W)], constant_values=fill)


def _unflat(v, S, X, Y):
    return v[..., :S * (X + 2) * (Y + 2)].reshape(v.shape[:-1] + (S, X + 2, Y + 2))[..., 1:-1, 1:-1]


def _offsets_flat(Y):
    return jnp.asarray(OFFSETS[:, 0] * (Y + 2) + OFFSETS[:, 1], jnp.int32)


def _ordered_iterate(update, x0, sched, tol, max_rounds, reverse, relative):
    """Passes of update(x, e) over the schedule windows until the max change (relative to max |x| if
    relative) drops below tol."""
    idx, st, K = sched
    W = idx.shape[0] - (st.shape[0] - 1)

    def one_pass(x):
        def body(i, x):
            k = K - 1 - i if reverse else i
            e = lax.dynamic_slice(idx, (st[k],), (W,))
            return x.at[e].set(update(x, e, st[k]), unique_indices=True)
        return lax.fori_loop(0, K, body, x)

    def cond(s):
        it, _, err = s
        return (it < max_rounds) & (err > tol)

    def body(s):
        it, x, _ = s
        xn = one_pass(x)
        a, b = xn[:-W], x[:-W]                              # dummy slots excluded
        if relative:
            err = jnp.max(jnp.abs(a - b)) / jnp.maximum(jnp.max(jnp.abs(a)), 1e-30)
        else:
            err = jnp.max(jnp.where(a < BIG / 2, jnp.abs(a - b), 0.0))
        return it + 1, xn, err

    it, x, err = lax.while_loop(cond, body, (jnp.int32(0), x0, jnp.asarray(jnp.inf, x0.dtype)))
    return x


def _soft_fixed_point(c, T, srcc, sched, tol, max_rounds):
    S, X, Y = srcc.shape
    W = sched[0].shape[0] - S * X * Y
    Np = (X + 2) * (Y + 2)
    cp = _flat_pad(c[:, None], BIG, 0)                       # [8, Np]
    sp_ = _flat_pad(srcc, BIG, W)
    off = _offsets_flat(Y)

    idx = sched[0]
    cs = jnp.take(cp, idx % Np, axis=1)                        # step costs in schedule order [8, S X Y + W]
    ss = jnp.take(sp_, idx)

    def update(V, e, s0):
        nb = jnp.take(V, e[None, :] - off[:, None], mode="clip") + lax.dynamic_slice(cs, (jnp.int32(0), s0), (8, W))
        return _softmin_list([lax.dynamic_slice(ss, (s0,), (W,))] + [nb[k] for k in range(8)], T)

    V = _ordered_iterate(update, sp_, sched, tol, max_rounds, False, False)
    return jnp.minimum(_unflat(V, S, X, Y), BIG)


def _lin_iterate(Pw, h, sched, reverse, rtol=2e-6, max_rounds=200):
    """mu = h + Pw mu, (Pw mu)(v) = sum_k Pw_k(v) mu(v - d_k); Pw: [8, S, X, Y]. Forward (predecessor) weights
    are solved in schedule order, transposed (successor) weights in reverse order."""
    S, X, Y = h.shape
    W = sched[0].shape[0] - S * X * Y
    Pp = _flat_pad(Pw, 0.0, W)                                # [8, L]
    hp = _flat_pad(h, 0.0, W)
    off = _offsets_flat(Y)

    idx = sched[0]
    Ps = jnp.take(Pp, idx, axis=1)                             # weights in schedule order [8, S X Y + W]
    hs = jnp.take(hp, idx)

    def update(mu, e, s0):
        nb = jnp.take(mu, e[None, :] - off[:, None], mode="clip") * lax.dynamic_slice(Ps, (jnp.int32(0), s0), (8, W))
        out = lax.dynamic_slice(hs, (s0,), (W,))
        for k in range(8):
            out = out + nb[k]
        return out

    mu = _ordered_iterate(update, hp, sched, rtol, max_rounds, reverse, True)
    return _unflat(mu, S, X, Y)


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


@partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _soft_solve(c, T, srcc, sched, tol, max_rounds):
    return _soft_fixed_point(c, T, srcc, sched, tol, max_rounds)


def _soft_solve_fwd(c, T, srcc, sched, tol, max_rounds):
    V = _soft_fixed_point(c, T, srcc, sched, tol, max_rounds)
    return V, (V, c, T, srcc, sched)


def _soft_solve_bwd(tol, max_rounds, res, Vbar):
    V, c, T, srcc, sched = res
    P = _pred_weights(V, c, T, srcc)
    Vbar = jnp.where(V < BIG / 2, Vbar, 0.0)
    lam = _lin_solve_T(P, Vbar, sched)
    _, vjp = jax.vjp(lambda c_, T_: _jacobi(V, c_, T_, srcc), c, T)
    cbar, Tbar = vjp(lam)
    return cbar, Tbar, jnp.zeros_like(srcc), None


_soft_solve.defvjp(_soft_solve_fwd, _soft_solve_bwd)


# ----------------------------------------------------------------------------------------------------------
# linear solves mu = h + P mu, (P mu)(v) = sum_k P_k(v) mu(v - d_k);  P: [8, S, X, Y]
# ----------------------------------------------------------------------------------------------------------
def _transpose_weights(P):
    """Q with (Q mu)(u) = (P^T mu)(u): Q_j(u) = P_k(u + d_k), j = opposite(k)."""
    return jnp.stack([_shift(P[OPPOSITE[j]], -OFFSETS[OPPOSITE[j]], 0.0) for j in range(8)])


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _lin_solve(P, h, sched, reverse, rtol=2e-6):
    return _lin_iterate(P, h, sched, reverse, rtol)


def _lin_solve_fwd(P, h, sched, reverse, rtol=2e-6):
    mu = _lin_iterate(P, h, sched, reverse, rtol)
    return mu, (P, mu, sched)


def _lin_solve_bwd(reverse, rtol, res, mubar):
    P, mu, sched = res
    nu = _lin_iterate(_transpose_weights(P), mubar, sched, not reverse, rtol)
    sh = _shifted_all(mu, 0.0)
    Pbar = jnp.stack([nu * sh[k] for k in range(8)])
    return Pbar, nu, None


_lin_solve.defvjp(_lin_solve_fwd, _lin_solve_bwd)


def _lin_solve_T(P, g, sched, rtol=2e-6):
    """lam = g + P^T lam (reverse flow from targets toward the source; reverse schedule order)."""
    return _lin_solve(_transpose_weights(P), g, sched, True, rtol)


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
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    return _soft_solve(c, T, srcc, _schedule(c, sources), float(tol), int(max_rounds))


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
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    sched = _schedule(c, sources)
    V = _soft_solve(c, T, srcc, sched, float(tol), 100)
    reach = V < BIG / 2
    g = reach.astype(c.dtype) if targets is None else jnp.where(reach, targets, 0.0).astype(c.dtype)
    P = _pred_weights(V, c, T, srcc)
    lam = _lin_solve_T(P, g, sched, float(lin_rtol))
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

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
Soft distances are solved by Gauss-Seidel passes over the cells sorted by distance from each source (buckets of
width <= half a step cost, all sources vectorised per window; the sort runs on the host via ``pure_callback``,
no gradient). The first pass follows the exact (hard) distances from scipy's Dijkstra, which are also the
starting upper bound; the next passes are re-sorted by the current soft estimate (the hard order misplaces
cells where the path entropy jumps), and each pass is linear (E = exp(-(V - r) / T) relative to the previous
estimate r, so no exp inside the sequential loop). About 5 passes reach tol; the order only sets the speed,
not the fixed point of the full all-paths recursion. The flow solves use the same schedule (reverse order for
the flow toward the source).
Gradients never go through the iterations: the soft distances carry a custom VJP at the fixed point (one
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
    "edge_flows", "hard_distances", "primary_field", "stratified_sources", "random_pairs",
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
# ordered Gauss-Seidel schedule (cells sorted by distance from each source; order from the host, no gradient)
# ----------------------------------------------------------------------------------------------------------
# Layout: S sources on the *padded* grid [S, X + 2, Y + 2] (a blocked border, so every neighbour of a cell is a
# slot) flattened, plus one "nowhere" slot at S * Np. A schedule lists the reachable (source, cell) slots sorted by
# floor(key / delta), key = the current distance estimate, delta <= half the smallest step cost: a step with
# weight above exp(-(c_min - delta) / T) always comes from an earlier bucket. Values live in *schedule order*
# (positions 0 .. S X Y + W - 1, then a sentinel position that stays 0 or BIG), so a window of W consecutive
# positions is read with one gather of its 8 neighbour positions and written with one dynamic_update_slice.
# Every bucket starts a window (larger buckets are split); a window running into the next bucket is harmless
# (those entries are recomputed in their own window).
#
# Soft distances are solved in the linear domain relative to a reference r (the previous estimate):
# E(v) = exp(-(V(v) - r(v)) / T) obeys E = b + A E with A_k(v) = exp(-(r(v - d_k) + c_k(v) - r(v)) / T), a
# linear Gauss-Seidel pass needs no exp, and E stays O(1). Starting from the hard distances (an upper bound; the
# soft-min operator is monotone, so the passes decrease monotonically to the fixed point), the first pass runs
# in the hard order, which misorders cells near ridges of the path entropy (it leaves errors of 4 step-costs
# on the benchmark grid, hence 9-10 passes in that order alone); the schedule is then re-sorted (and
# re-referenced) by the current estimate after each of the first two passes, after which 2-3 more passes
# reach tol = 1e-3 (5 in all on the benchmark grid). Re-sorting costs about three passes (host sort, new
# neighbour table, new weights), so it is not repeated after that unless E grows large.

def grid_graph(c):
    """Host: direction costs ``c [8, X, Y]`` (``direction_costs``) -> scipy CSR graph over cells ``x * Y + y``
    (blocked steps, cost >= BIG / 2, left out). Used for the hard distances and by the benchmark's Dijkstra."""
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


def _dijkstra_host(c, sources):
    from scipy.sparse.csgraph import dijkstra
    c = np.asarray(c, np.float64)
    _, X, Y = c.shape
    sources = np.asarray(sources).reshape(-1, 2).astype(np.int64)
    sx = np.clip(sources[:, 0], 0, X - 1)
    sy = np.clip(sources[:, 1], 0, Y - 1)
    D = dijkstra(grid_graph(c), indices=sx * Y + sy, min_only=False).reshape(-1, X, Y)
    D = np.where(np.isfinite(D), D, BIG)
    D32 = D.astype(np.float32)
    return np.where(D32 < D, np.nextafter(D32, np.float32(np.inf)), D32)     # rounded up: still an upper bound


def hard_distances(c, sources):
    """Exact shortest-path distances [S, X, Y] from ``sources`` (scipy Dijkstra on the host; BIG where
    unreachable), rounded up to float32 (the callback returns float32 in either precision mode). No gradient."""
    c = lax.stop_gradient(jnp.asarray(c))
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    D = jax.pure_callback(_dijkstra_host, jax.ShapeDtypeStruct((sources.shape[0],) + c.shape[1:], jnp.float32),
                          c, sources, vmap_method="sequential")
    return D.astype(c.dtype)


def _window(S, X, Y):
    """Static window width: about the mean bucket size (S X Y entries over ~2 (X + Y) buckets)."""
    n = S * X * Y / (2.0 * (X + Y))
    return int(min(8192, max(128, 1 << int(np.round(np.log2(max(n, 1.0)))))))


def _bucket_width(c_min, T):
    """delta: in-bucket couplings weigh at most exp(-(c_min - delta) / T)."""
    return float(np.clip(c_min - 5.0 * T, 0.25 * c_min, 0.5 * c_min))


def _order_host(keys, c_min, T, W):
    """Host: keys [S, X, Y] (>= BIG / 2: not scheduled) -> (idx [M] natural flat entry s X Y + x Y + y of each
    position, S X Y (nowhere) for the dummies and the sentinel; pidx [M] the same in the padded layout,
    nowhere S Np; starts [S X Y + 1] window starts; K number of windows), M = S X Y + W + 1."""
    keys = np.asarray(keys)
    S, X, Y = keys.shape
    n, Yp, Np = S * X * Y, Y + 2, (X + 2) * (Y + 2)
    delta = _bucket_width(float(c_min), float(T))
    kf = keys.reshape(-1)
    ent = np.flatnonzero(kf < BIG / 2)
    b = np.floor(kf[ent] * (1.0 / delta))
    if b.size:
        b -= b.min()
    b = b.astype(np.uint16 if b.size and b.max() < 65535 else np.int64)
    o = np.argsort(b, kind="stable")                           # radix sort for uint16
    b, ent = b[o], ent[o].astype(np.int32)
    L = ent.size
    idx = np.full(n + W + 1, n, np.int32)
    idx[:L] = ent
    s, cell = np.divmod(ent, np.int32(X * Y))
    x, y = np.divmod(cell, np.int32(Y))
    pidx = np.full(n + W + 1, S * Np, np.int32)
    pidx[:L] = s * Np + (x + 1) * Yp + y + 1
    first = np.flatnonzero(np.r_[True, b[1:] != b[:-1]]) if L else np.zeros(0, np.int64)
    sizes = np.diff(np.r_[first, L])
    nw = -(-sizes // W)
    starts = np.repeat(first, nw) + W * (np.arange(nw.sum()) - np.repeat(np.cumsum(nw) - nw, nw))
    st = np.zeros(n + 1, np.int32)
    st[:starts.size] = starts
    return idx, pidx, st, np.int32(starts.size)


class _Sched(NamedTuple):
    idx: jnp.ndarray      # [M] natural flat entry of each position (S X Y = nowhere: dummies, sentinel M - 1)
    pos: jnp.ndarray      # [S X Y] position of each natural entry (sentinel M - 1 if not scheduled)
    nbr: jnp.ndarray      # [8, M] position of the neighbour v - d_k (sentinel if none)
    starts: jnp.ndarray   # [S X Y + 1] window starts
    K: jnp.ndarray        # number of windows


def _schedule(keys, c_min, T, W):
    """Schedule sorted by ``keys`` [S, X, Y] (no gradient)."""
    keys = lax.stop_gradient(keys)
    S, X, Y = keys.shape
    n, Np = S * X * Y, (X + 2) * (Y + 2)
    M = n + W + 1
    shapes = (jax.ShapeDtypeStruct((M,), jnp.int32), jax.ShapeDtypeStruct((M,), jnp.int32),
              jax.ShapeDtypeStruct((n + 1,), jnp.int32), jax.ShapeDtypeStruct((), jnp.int32))
    idx, pidx, st, K = jax.pure_callback(partial(_order_host, W=W), shapes, keys, lax.stop_gradient(c_min),
                                         lax.stop_gradient(T), vmap_method="sequential")
    sent = jnp.int32(M - 1)
    ar = jnp.arange(M, dtype=jnp.int32)
    pos = jnp.full((n,), sent, jnp.int32).at[idx].set(ar, mode="drop")
    ppos = jnp.full((S * Np,), sent, jnp.int32).at[pidx].set(ar, mode="drop")
    off = _offsets_flat(Y)
    nbr = jnp.take(ppos, pidx[None, :] - off[:, None], mode="fill", fill_value=M - 1)
    nbr = jnp.where(pidx[None, :] < S * Np, nbr, sent)
    return _Sched(idx, pos, nbr, st, K)


def _to_sched(a, sched, fill):
    """Natural [..., S, X, Y] -> schedule order [..., M] (dummies and the sentinel hold fill)."""
    a = a.reshape(a.shape[:-3] + (-1,))
    return jnp.take(a, sched.idx, axis=-1, mode="fill", fill_value=fill)


def _from_sched(v, sched, S, X, Y):
    """Schedule order [..., M] -> natural [..., S, X, Y] (unscheduled entries get the sentinel's value)."""
    return jnp.take(v, sched.pos, axis=-1, mode="clip").reshape(v.shape[:-1] + (S, X, Y))


def _offsets_flat(Y):
    return jnp.asarray(OFFSETS[:, 0] * (Y + 2) + OFFSETS[:, 1], jnp.int32)


def _linear_pass(x, A, b, sched, reverse, cap=None):
    """One ordered Gauss-Seidel pass of x = b + A x, (A x)(p) = sum_k A[k, p] x[nbr[k, p]]; x, b: [M], A: [8, M]."""
    W = sched.idx.shape[0] - sched.starts.shape[0]
    K = sched.K

    def body(i, x):
        s0 = sched.starts[K - 1 - i if reverse else i]
        z = jnp.zeros((), s0.dtype)
        nb = jnp.take(x, lax.dynamic_slice(sched.nbr, (z, s0), (8, W)), mode="clip")
        new = lax.dynamic_slice(b, (s0,), (W,)) + jnp.sum(lax.dynamic_slice(A, (z, s0), (8, W)) * nb, axis=0)
        if cap is not None:
            new = jnp.minimum(new, cap)
        return lax.dynamic_update_slice(x, new, (s0,))

    return lax.fori_loop(0, K, body, x)


def _soft_fixed_point(c, T, srcc, D, tol, max_rounds, n_resort=2):
    """Soft distances [S, X, Y] from the hard distances D (an upper bound) by linear Gauss-Seidel passes, re-sorted
    and re-referenced after each of the first ``n_resort`` passes (and whenever E grows large); returns them with
    the schedule of the last pass for the flow solves. Stops when a pass changes no V by more than tol."""
    S, X, Y = srcc.shape
    W = _window(S, X, Y)
    c_min = jnp.min(c)
    cap = jnp.asarray(1e30 if c.dtype == jnp.float32 else 1e250, c.dtype)
    reach = D < BIG / 2

    def prep(V):
        """Schedule sorted by V, reference r = V: A_k = exp(-(r(v - d_k) + c_k - r(v)) / T), b, E = 1."""
        sched = _schedule(V, c_min, T, W)
        sh = _shifted_all(V, BIG)
        A = jnp.stack([jnp.exp(-jnp.minimum(sh[k] + c[k] - V, BIG) / T) for k in range(8)])   # [8, S, X, Y]
        b = jnp.exp(-jnp.minimum(srcc - V, BIG) / T)
        x = (sched.idx < S * X * Y).astype(c.dtype)                   # E = 1 on the scheduled entries
        return sched, _to_sched(A, sched, 0.0), _to_sched(b, sched, 0.0), x, V

    def cond(s):
        it, err = s[0], s[-1]
        return (it < max_rounds) & (err > tol)

    def body(s):
        it, V, resort, sched, A, b, x, r, _ = s
        sched, A, b, x, r = lax.cond(resort, lambda: prep(V), lambda: (sched, A, b, x, r))   # one trace of prep
        xn = _linear_pass(x, A, b, sched, False, cap)
        Vn = jnp.where(reach, r - T * jnp.log(jnp.maximum(_from_sched(xn, sched, S, X, Y), 1e-30)), BIG)
        err = jnp.max(jnp.where(reach, jnp.abs(Vn - V), 0.0))
        resort = (it < n_resort) | (jnp.max(xn) > 1e-6 * cap)
        return it + 1, Vn, resort, sched, A, b, xn, r, err

    V0 = jnp.where(reach, D, BIG).astype(c.dtype)
    init = jax.eval_shape(prep, V0)                                 # placeholders, replaced in the first round
    init = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), init)
    s = (jnp.int32(0), V0, jnp.bool_(True)) + tuple(init) + (jnp.asarray(jnp.inf, c.dtype),)
    s = lax.while_loop(cond, body, s)
    return s[1], s[3]


def _lin_iterate(Pw, h, sched, reverse, rtol=2e-6, max_rounds=200):
    """mu = h + Pw mu, (Pw mu)(v) = sum_k Pw_k(v) mu(v - d_k); Pw: [8, S, X, Y]. Passes in schedule order
    (predecessor weights) or reverse order (transposed, successor weights) until the max change relative to
    max |mu| drops below rtol."""
    S, X, Y = h.shape
    A = _to_sched(Pw, sched, 0.0)
    b = _to_sched(h, sched, 0.0)

    def cond(s):
        it, _, err = s
        return (it < max_rounds) & (err > rtol)

    def body(s):
        it, x, _ = s
        xn = _linear_pass(x, A, b, sched, reverse)
        err = jnp.max(jnp.abs(xn - x)) / jnp.maximum(jnp.max(jnp.abs(xn)), 1e-30)
        return it + 1, xn, err

    _, mu, _ = lax.while_loop(cond, body, (jnp.int32(0), b, jnp.asarray(jnp.inf, h.dtype)))
    return _from_sched(mu, sched, S, X, Y)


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


@jax.custom_vjp
def _at_fixed_point(c, T, srcc, V, sched):
    """Identity on the converged V with the implicit VJP of the fixed point V = F(V; c, T)."""
    return V


def _at_fixed_point_fwd(c, T, srcc, V, sched):
    return V, (V, c, T, srcc, sched)


def _at_fixed_point_bwd(res, Vbar):
    V, c, T, srcc, sched = res
    P = _pred_weights(V, c, T, srcc)
    Vbar = jnp.where(V < BIG / 2, Vbar, 0.0)
    lam = _lin_solve_T(P, Vbar, sched)
    _, vjp = jax.vjp(lambda c_, T_: _jacobi(V, c_, T_, srcc), c, T)
    cbar, Tbar = vjp(lam)
    return cbar, Tbar, jnp.zeros_like(srcc), jnp.zeros_like(V), None


_at_fixed_point.defvjp(_at_fixed_point_fwd, _at_fixed_point_bwd)


def _soft_solve(c, T, srcc, D, tol, max_rounds):
    """(V [S, X, Y], schedule): soft distances (differentiable in c and T at the fixed point) and the schedule
    of the last pass (no gradient)."""
    V, sched = _soft_fixed_point(lax.stop_gradient(c), lax.stop_gradient(T), srcc, D, tol, max_rounds)
    return _at_fixed_point(c, T, srcc, V, sched), sched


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
    return _soft_solve(c, T, srcc, hard_distances(c, sources), float(tol), int(max_rounds))[0]


def soft_distances(grid: FloorGrid, sources, T, tol=1e-4, max_rounds=100):
    """Soft distances on ``grid`` from ``sources`` ([S, 2] int). Returns [S, X, Y] in cell-cost units."""
    return soft_distances_from_costs(direction_costs(grid.walk, grid.cost), sources, T, tol, max_rounds)


def _flows(c, sources, T, targets, tol, lin_rtol, half=False):
    """(visits, inflow, V, g) as in ``edge_flows``; half=True: targets weighted g_t = 1 / V_s(t) (t != s), for
    the half-trip estimator of ``primary_field``."""
    c = jnp.asarray(c)
    T = jnp.asarray(T, c.dtype)
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    srcc = _source_costs(c.shape[1:], sources, c.dtype)
    V, sched = _soft_solve(c, T, srcc, hard_distances(c, sources), float(tol), 100)
    reach = V < BIG / 2
    if half:
        ok = reach & (srcc > 0) & (V > 0)
        g = jnp.where(ok, 1.0 / jnp.where(ok, V, 1.0), 0.0)
    elif targets is None:
        g = reach.astype(c.dtype)
    else:
        g = jnp.where(reach, targets, 0.0).astype(c.dtype)
    P = _pred_weights(V, c, T, srcc)
    lam = _lin_solve_T(P, g, sched, float(lin_rtol))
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


def _half_trip_sums(c, sources, w, T, tol, lin_rtol):
    """Weighted sums (visits [X, Y], inflows [8, X, Y], trips) of the half-trip estimator over ``sources``.

    A trip s -> t counts its visit of v with weight 2 h, h = V_s(v) / V_s(t) (the trip's progress at v; 0 at s,
    1 at t): one flow solve per source with target weights 1 / V_s(t), times 2 V_s(v). Summed over all ordered
    pairs this is the plain all-pairs field, because h(s, t, v) + h(t, s, v) = (V_s(v) + V_t(v)) / V_st = 1 on
    the paths (up to -T log n_st(v) / V_st: a bias of 0.15% rms at T = 0.1 and 0.5% at T = 0.3 on a 48x48
    grid, up to 0.7% on a 12x14 room's short trips; measured against all sources), and it drops the 1/r flow spike around each sampled source that dominates the variance of
    the plain estimator (128x128 benchmark: corr 0.99 with the all-pairs field at 50 sources instead of 0.94).
    The s -> s trips add one visit at s. Steps are weighted by the mean of V_s at their two ends.
    """
    X, Y = c.shape[1:]
    lam, inflow, V, _ = _flows(c, sources, T, None, tol, lin_rtol, half=True)
    reach = V < BIG / 2
    Vr = jnp.where(reach, V, 0.0)
    at_src = (_source_costs((X, Y), sources, c.dtype) == 0).astype(c.dtype)
    visits = 2.0 * Vr * lam + at_src
    inflow = inflow * (Vr[:, None] + jnp.stack(_shifted_all(Vr, 0.0), axis=1))
    return (jnp.einsum("s,sxy->xy", w, visits), jnp.einsum("s,skxy->kxy", w, inflow),
            jnp.sum(w * jnp.sum(reach, axis=(1, 2))))


@partial(jax.jit, static_argnames=("n_sources", "estimator", "n_pairs", "chunk", "tol", "lin_rtol"))
def primary_field(grid: FloorGrid, key, T=0.1, n_sources=64, estimator="sources", n_pairs=500,
                  chunk=64, tol=1e-3, lin_rtol=1e-4):
    """Primary motion field (expected visits and walking directions per cell).

    estimator='sources': ~n_sources stratified random sources x all reachable targets, each source weighted
        by its block's walkable cells, each trip's visits weighted by twice its progress (half-trip
        estimator, ``_half_trip_sums``; one solve per source serves all its targets; 32 sources beat the
        paper's 500 pairs by far). estimator='pairs': the paper's n_pairs random pairs (one solve per pair, plain counts).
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
        if tgt is None:
            return _half_trip_sums(c, s, w, T, tol, lin_rtol)
        lam, inflow, _, g = _flows(c, s, T, tt, tol, lin_rtol)
        return (jnp.einsum("s,sxy->xy", w, lam), jnp.einsum("s,skxy->kxy", w, inflow),
                jnp.sum(w * jnp.sum(g, axis=(1, 2))))

    vs, fs, ns = lax.map(one, (src_p, w_p, t_p))
    return _field_from_flows(vs.sum(0), fs.sum(0), ns.sum())

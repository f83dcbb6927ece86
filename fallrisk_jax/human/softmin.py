"""Soft-min Bellman solver of the path model and its implicit gradients (custom VJPs at the fixed point).

Numerics
--------
Soft distances are solved by Gauss-Seidel passes over the cells sorted by distance from each source (buckets
of width <= half a step cost, all sources vectorised per window; the sort runs on the host via
``pure_callback``, no gradient). The first pass follows the exact (hard) distances from scipy's Dijkstra,
which are also the starting upper bound; the next passes are re-sorted by the current soft estimate (the hard
order misplaces cells where the path entropy jumps), and each pass is linear (E = exp(-(V - r) / T) relative
to the previous estimate r, so no exp inside the sequential loop). About 5 passes reach tol; the order only
sets the speed, not the fixed point of the full all-paths recursion. The flow solves use the same schedule
(reverse order for the flow toward the source).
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

from fallrisk_jax.human.grid import BIG, OFFSETS, OPPOSITE, _shift, _shifted_all


def _softmin_exps(terms, T):
    """``(m, [exp((m - a) / T) for a in terms], their sum)`` for equally shaped arrays, ``m`` their
    elementwise minimum (no gradient through it). Lists, not a stacked axis: fuses into one loop, much faster
    on CPU."""
    m = terms[0]
    for a in terms[1:]:
        m = jnp.minimum(m, a)
    m = lax.stop_gradient(m)
    e = [jnp.exp((m - a) / T) for a in terms]
    s = e[0]
    for x in e[1:]:
        s = s + x
    return m, e, s


def _softmin_list(terms, T):
    """Elementwise soft-min of a list of equally shaped arrays."""
    m, _, s = _softmin_exps(terms, T)
    return m - T * jnp.log(s)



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
# Layout: S sources on the *padded* grid [S, X + 2, Y + 2] (a blocked border, so every neighbour of a cell is
# a slot) flattened, plus one "nowhere" slot at S * Np. A schedule lists the reachable (source, cell) slots
# sorted by floor(key / delta), key = the current distance estimate, delta <= half the smallest step cost: a
# step with weight above exp(-(c_min - delta) / T) always comes from an earlier bucket. Values live in
# *schedule order* (positions 0 .. S X Y + W - 1, then a sentinel position that stays 0 or BIG), so a window
# of W consecutive positions is read with one gather of its 8 neighbour positions and written with one
# dynamic_update_slice. Every bucket starts a window (larger buckets are split); a window running into the
# next bucket is harmless (those entries are recomputed in their own window).
#
# Soft distances are solved in the linear domain relative to a reference r (the previous estimate):
# E(v) = exp(-(V(v) - r(v)) / T) obeys E = b + A E with A_k(v) = exp(-(r(v - d_k) + c_k(v) - r(v)) / T), a
# linear Gauss-Seidel pass needs no exp, and E stays O(1). Starting from the hard distances (an upper bound;
# the soft-min operator is monotone, so the passes decrease monotonically to the fixed point), the first pass
# runs in the hard order, which misorders cells near ridges of the path entropy (it leaves errors of 4
# step-costs on the benchmark grid, hence 9-10 passes in that order alone); the schedule is then re-sorted
# (and re-referenced) by the current estimate after each of the first two passes, after which 2-3 more passes
# reach tol = 1e-3 (5 in all on the benchmark grid). Re-sorting costs about three passes (host sort, new
# neighbour table, new weights), so it is not repeated after that unless E grows large.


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
    """One ordered Gauss-Seidel pass of x = b + A x, (A x)(p) = sum_k A[k, p] x[nbr[k, p]];
    x, b: [M], A: [8, M]."""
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
    """Soft distances [S, X, Y] from the hard distances D (an upper bound) by linear Gauss-Seidel passes,
    re-sorted and re-referenced after each of the first ``n_resort`` passes (and whenever E grows large);
    returns them with the schedule of the last pass for the flow solves. Stops when a pass changes no V by
    more than tol."""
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
        # one trace of prep
        sched, A, b, x, r = lax.cond(resort, lambda: prep(V), lambda: (sched, A, b, x, r))
        xn = _linear_pass(x, A, b, sched, False, cap)
        Vn = jnp.where(reach, r - T * jnp.log(jnp.maximum(_from_sched(xn, sched, S, X, Y), 1e-30)), BIG)
        err = jnp.max(jnp.where(reach, jnp.abs(Vn - V), 0.0))
        resort = (it < n_resort) | (jnp.max(xn) > 1e-6 * cap)
        return it + 1, Vn, resort, sched, A, b, xn, r, err

    V0 = jnp.where(reach, D, BIG).astype(c.dtype)
    init = jax.eval_shape(prep, V0)                         # placeholders, replaced in the first round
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

    Returns [8, S, X, Y]. Differentiable in V, c, T. With the source term, weights sum to 1 on reachable
    cells.
    """
    _, e, s = _softmin_exps(_terms(V, c, srcc), T)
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

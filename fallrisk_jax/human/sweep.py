"""Alternating raster Gauss-Seidel sweeps on the floor grid: the device solvers of the path model (no host, no
sort).

The recursions of the path model are solved by the same sweeps (fast-sweeping style):

* min-plus (hard distances): ``x(v) = min(b(v), min_k x(v - d_k) + a_k(v))``;
* log-domain soft-min (the reference of the soft distances):
  ``x(v) = softmin_T(b(v), x(v - d_k) + a_k(v))``;
* linear (soft distances in the exp domain): ``x(v) = b(v) + sum_k a_k(v) x(v - d_k)`` with ``a >= 0``;
* its transpose (expected-visit flows): ``x(v) = b(v) + rho(v) sum_k a_k(v + d_k) x(v + d_k)``, read from
  the same coefficients (no transposed copy).

Layout
------
The solvers work in the *padded line layout* ``[..., X + 2, Y + 2, S]`` (``to_lines``): the sources last (a
line is a block of contiguous source vectors), one padding cell on every side of the grid (``fill``: inf for
min-plus, 0 for linear; the padding is never updated), so every neighbour is a plain slice. Coefficients are
``[8, ..., X + 2, Y + 2, S or 1]`` (S = 1: shared by the sources) in the direction convention of
``grid.OFFSETS``. One *round* is four sweeps: lines x = 1 .. X, then back X .. 1 (one loop of 2 X steps, the
direction a runtime function of the step: one compiled body), then the columns y = 1 .. Y and back (a second
body slicing the other axis, reading and writing the columns in place: no transposed copy of the unknowns or
of the coefficients, which would cost as much as a round at 8 rooms x 64 sources). A sweep updates one line at
a time from the current values of its two neighbouring lines (in place, ``lax.fori_loop``), the cells within
the line together (Jacobi). A sweep along +x therefore carries the solution along every path whose steps all
have dx = +1 (three of the eight directions); the four sweeps cover every straight stretch of a path, and a
round carries it around the turns met in the sweep order. Shortest paths in a room turn a few times, so a few
rounds converge (``lax.while_loop``: until nothing changes, or the change is below the tolerance).

Every operation is elementwise within a line and per line along the sweep, and blocked cells have zero
(linear) or infinite (min-plus) couplings: a room padded with blocked cells on its high-x / high-y sides gets
bit-identical values in its own cells (batches of rooms of different sizes, ``tests/test_determinism``).
Under ``vmap`` the loops run as one program for the whole batch (the while loop until every member has
converged, each member frozen at its own convergence).
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from fallrisk_jax.human.grid import OFFSETS

__all__ = ["to_lines", "from_lines", "interior", "pad_interior", "neighbours",
           "minplus_lines", "softmin_lines", "linear_lines", "minplus_solve", "linear_solve",
           "softmin_rounds"]


# ------------------------------------------------------------------------------------------------- layout
def to_lines(x, fill):
    """``[..., S, X, Y]`` -> padded line layout ``[..., X + 2, Y + 2, S]`` (``fill`` on the border)."""
    x = jnp.moveaxis(x, -3, -1)
    return jnp.pad(x, [(0, 0)] * (x.ndim - 3) + [(1, 1), (1, 1), (0, 0)], constant_values=fill)


def interior(xp):
    """The grid's own cells ``[..., X, Y, S]`` of a padded line-layout array."""
    return xp[..., 1:-1, 1:-1, :]


def from_lines(xp):
    """Padded line layout -> ``[..., S, X, Y]``."""
    return jnp.moveaxis(interior(xp), -1, -3)


def pad_interior(x, fill):
    """``[..., X, Y, S]`` -> ``[..., X + 2, Y + 2, S]``."""
    return jnp.pad(x, [(0, 0)] * (x.ndim - 3) + [(1, 1), (1, 1), (0, 0)], constant_values=fill)


def neighbours(xp, sign=-1):
    """``[x(v + sign d_k) for k]`` over the interior cells v of a padded line-layout array (``sign = -1``:
    the predecessors along direction k, ``+1``: the successors)."""
    X, Y = xp.shape[-3] - 2, xp.shape[-2] - 2
    out = []
    for dx, dy in OFFSETS:
        ox, oy = 1 + sign * dx, 1 + sign * dy
        out.append(xp[..., ox:ox + X, oy:oy + Y, :])
    return out


# -------------------------------------------------------------------------------------------- one sweep
def _line(arr, axis, i, dl, da, n):
    """Line ``i + dl`` of a padded line-layout array along ``axis`` (0: the rows x = i, axis -3; 1: the
    columns y = i, axis -2; kept, size 1), cells ``1 + da .. n + da`` along it (the other axis)."""
    la, ca = (arr.ndim - 3, arr.ndim - 2) if axis == 0 else (arr.ndim - 2, arr.ndim - 3)
    line = lax.dynamic_slice_in_dim(arr, i + dl, 1, axis=la)
    return lax.slice_in_dim(line, 1 + da, 1 + da + n, axis=ca)


def _offsets(axis, dx, dy):
    """(offset across the lines, offset along a line) of the grid offset (dx, dy) for a sweep on ``axis``."""
    return (int(dx), int(dy)) if axis == 0 else (int(dy), int(dx))


def _sweep_pair(xp, coefs, update, axis):
    """Sweep the lines 1 .. L of a padded line-layout array along ``axis`` (0: rows x, 1: columns y, read
    and written in place: no transposed copies), then back L .. 1, in one loop of 2 L steps (the line index
    a function of the step: one compiled body per axis). ``update(axis, i, xp, coefs, n) -> new interior of
    line i`` (line axis kept, size 1), reading the current values in place."""
    nd = xp.ndim
    la, ca = (nd - 3, nd - 2) if axis == 0 else (nd - 2, nd - 3)
    L, n = xp.shape[la] - 2, xp.shape[ca] - 2

    def body(j, xp):
        i = jnp.where(j < L, j + 1, 2 * L - j)
        new = update(axis, i, xp, coefs, n)
        zero = jnp.zeros_like(i)                      # int64 under x64
        start = [zero] * nd
        start[la] = i
        start[ca] = zero + 1
        return lax.dynamic_update_slice(xp, new.astype(xp.dtype), start)

    return lax.fori_loop(0, 2 * L, body, xp)


def _round(xp, coefs, update):
    """+x, -x sweeps, then +y, -y (the columns in place)."""
    return _sweep_pair(_sweep_pair(xp, coefs, update, 0), coefs, update, 1)


def _sweep_one(xp, coefs, update, axis, forward):
    """One sweep of the lines 1 .. L along ``axis`` (``forward``) or L .. 1, in place (``lax.fori_loop``);
    ``update(axis, i, xp, coefs, n, forward)``."""
    nd = xp.ndim
    la, ca = (nd - 3, nd - 2) if axis == 0 else (nd - 2, nd - 3)
    L, n = xp.shape[la] - 2, xp.shape[ca] - 2

    def body(j, xp):
        i = j + 1 if forward else L - j
        new = update(axis, i, xp, coefs, n, forward)
        zero = jnp.zeros_like(i)
        start = [zero] * nd
        start[la] = i
        start[ca] = zero + 1
        return lax.dynamic_update_slice(xp, new.astype(xp.dtype), start)

    return lax.fori_loop(0, L, body, xp)


def _update_minplus_upwind(axis, i, xp, a, n, forward):
    """Min-plus update of line i from the already swept neighbouring line only: the three directions whose
    step advances along the sweep (``x(v) = min(x(v), x(v - d_k) + a_k(v))``, k with d_k's component across
    the lines = +1 forward, -1 backward)."""
    x = _line(xp, axis, i, 0, 0, n)
    for k, (dx, dy) in enumerate(OFFSETS):
        dl, da = _offsets(axis, -dx, -dy)
        if dl == (-1 if forward else 1):
            x = jnp.minimum(x, _line(xp, axis, i, dl, da, n) + _line(a[k], axis, i, 0, 0, n))
    return x


def _pred_terms(axis, i, xp, a, n, combine):
    """``[combine(x(v - d_k), a_k(v)) for k]`` over the interior of line i."""
    out = []
    for k, (dx, dy) in enumerate(OFFSETS):
        dl, da = _offsets(axis, -dx, -dy)
        out.append(combine(_line(xp, axis, i, dl, da, n), _line(a[k], axis, i, 0, 0, n)))
    return out


def _update_minplus(axis, i, xp, coefs, n):
    a, b = coefs
    x = jnp.minimum(_line(b, axis, i, 0, 0, n), _line(xp, axis, i, 0, 0, n))
    for t in _pred_terms(axis, i, xp, a, n, lambda x_, a_: x_ + a_):
        x = jnp.minimum(x, t)
    return x


def _update_softmin(T):
    def update(axis, i, xp, coefs, n):
        a, b = coefs
        terms = [_line(b, axis, i, 0, 0, n)] + _pred_terms(axis, i, xp, a, n, lambda x_, a_: x_ + a_)
        m = terms[0]
        for t in terms[1:]:
            m = jnp.minimum(m, t)
        s = sum(jnp.exp((m - t) / T) for t in terms)
        return jnp.minimum(m - T * jnp.log(s), _line(xp, axis, i, 0, 0, n))
    return update


def _update_linear(axis, i, xp, coefs, n):
    a, b = coefs
    x = _line(b, axis, i, 0, 0, n)
    for t in _pred_terms(axis, i, xp, a, n, lambda x_, a_: x_ * a_):
        x = x + t
    return x


def _update_linear_t(axis, i, xp, coefs, n):
    a, b, rho = coefs
    acc = None
    for k, (dx, dy) in enumerate(OFFSETS):
        dl, da = _offsets(axis, dx, dy)
        t = _line(a[k], axis, i, dl, da, n) * _line(xp, axis, i, dl, da, n)
        acc = t if acc is None else acc + t
    return _line(b, axis, i, 0, 0, n) + _line(rho, axis, i, 0, 0, n) * acc


# --------------------------------------------------------------------------------------------- solvers
def minplus_lines(a, b, max_rounds=1000):
    """Least fixed point of x = min(b, min_k x(v - d_k) + a_k) (padded line layout; b's padding inf): exact
    shortest-path distances. Rounds until nothing changes (at most ``max_rounds``).

    Each sweep relaxes only the three upwind directions (fast-sweeping style: the +x sweep the steps with
    dx = +1 from the line it has just updated, and so on; every direction is in two of the four sweeps).
    The other terms of a full update read values the sweep has not changed since they were last relaxed,
    so the fixed point is the same, and bit for bit: a float min-plus fixed point is the minimum over the
    paths of each path's left-to-right float sum, whatever the order of the relaxations. 3 of 8 terms a
    cell, no right-hand side read."""
    def rnd(x):
        for axis in (0, 1):
            for fwd in (True, False):
                x = _sweep_one(x, a, _update_minplus_upwind, axis, fwd)
        return x

    def cond(s):
        it, _, changed = s
        return changed & (it < max_rounds)

    def body(s):
        it, x, _ = s
        xn = rnd(x)
        return it + 1, xn, jnp.any(xn != x)

    return lax.while_loop(cond, body, (jnp.int32(0), b, jnp.bool_(True)))[1]


def softmin_lines(a, b, x0, T, n=1):
    """``n`` rounds of the log-domain soft-min update x(v) = softmin_T(b(v), x(v - d_k) + a_k(v)) from an
    upper bound x0 (values only decrease). Padded line layout (padding inf)."""
    up = _update_softmin(T)
    return lax.fori_loop(0, n, lambda _, x: _round(x, (a, b), up), x0)


def linear_lines(a, b, x0, err_fn, tol, max_rounds=200, transpose=False, rho=None):
    """x = b + A x by rounds from x0 until ``err_fn(new, old) <= tol`` (at most ``max_rounds``), padded line
    layout (padding 0). ``transpose=False``: (A x)(v) = sum_k a_k(v) x(v - d_k); ``True``: (A^T x)(v) =
    rho(v) sum_k a_k(v + d_k) x(v + d_k) (the transposed system from the same coefficients, scaled per cell
    by ``rho``, default 1; ``a`` must be 0 on the padding). ``a``: [8, ...] or a sequence of the 8 direction
    arrays (no stacked copy needed). Returns (x, rounds)."""
    if transpose:
        rho = jnp.ones_like(b) if rho is None else rho
        co, up = (a, b, rho), _update_linear_t
    else:
        co, up = (a, b), _update_linear

    def cond(s):
        it, _, err = s
        return (it < max_rounds) & (err > tol)

    def body(s):
        it, x, _ = s
        xn = _round(x, co, up)
        return it + 1, xn, err_fn(xn, x)

    n, x, _ = lax.while_loop(cond, body, (jnp.int32(0), x0, jnp.asarray(jnp.inf, b.dtype)))
    return x, n


# ------------------------------------------------------------------------ [..., S, X, Y] front ends
def _coef_lines(a, fill):
    """[8, ..., S or 1, X, Y] -> [8, ..., X + 2, Y + 2, S or 1]."""
    return to_lines(a, fill)


def minplus_solve(a, b, cap, max_rounds=1000):
    """Least fixed point below ``cap`` of x = min(b, min_k x(v - d_k) + a_k): exact shortest-path distances
    from the sources in ``b`` [..., S, X, Y] (0 at a source, ``cap`` elsewhere) with step costs ``a``
    [8, ..., S or 1, X, Y] (at most ``cap``); values are clipped to ``cap``. Rounds until nothing changes
    (at most ``max_rounds``)."""
    x = minplus_lines(_coef_lines(jnp.minimum(a, cap), jnp.inf), to_lines(jnp.minimum(b, cap), jnp.inf),
                      max_rounds)
    return jnp.minimum(from_lines(x), cap)


def softmin_rounds(a, b, x0, T, cap, n=1):
    """``n`` rounds of the log-domain soft-min update x(v) = softmin_T(b(v), x(v - d_k) + a_k(v)) from an
    upper bound x0 (values only decrease; clipped to ``cap``): the exp domain's first reference, free of its
    range limit (the tied shortest paths of a 128 x 128 grid alone weigh e^86 relative to the hard
    distances). Shapes as in ``minplus_solve``."""
    x = softmin_lines(_coef_lines(jnp.minimum(a, cap), jnp.inf), to_lines(jnp.minimum(b, cap), jnp.inf),
                      to_lines(jnp.minimum(x0, cap), jnp.inf), T, n)
    return jnp.minimum(from_lines(x), cap)


def linear_solve(a, b, x0, err_fn, tol, max_rounds=200):
    """x = b + A x, (A x)(v) = sum_k a_k(v) x(v - d_k), by rounds from x0 [..., S, X, Y] until
    ``err_fn(new, old) <= tol`` (at most ``max_rounds``; err_fn gets padded line-layout arrays
    [..., X + 2, Y + 2, S], padding 0, reduces to a scalar). Returns (x, rounds)."""
    x, n = linear_lines(_coef_lines(a, 0.0), to_lines(b, 0.0), to_lines(x0, 0.0), err_fn, tol, max_rounds)
    return from_lines(x), n

"""Alternating raster Gauss-Seidel sweeps on the floor grid: the device solvers of the path model (no host, no
sort).

Both recursions of the path model are solved by the same sweeps (fast-sweeping style):

* min-plus (hard distances): ``x(v) = min(b(v), min_k x(v - d_k) + a_k(v))``;
* linear (soft distances in the exp domain, expected-visit flows and every adjoint):
  ``x(v) = b(v) + sum_k a_k(v) x(v - d_k)`` with ``a >= 0``.

Inputs are ``[..., S, X, Y]`` (S: the sources, any leading axes), coefficients ``[8, ..., S, X, Y]`` (or with
S = 1, broadcast) in the direction convention of ``grid.OFFSETS``. Internally the sources are the last axis
(``[X, Y, S]``: a row is one contiguous block, vectorised over the sources). One *round* is four sweeps:
rows x = 0 .. X-1, then x = X-1 .. 0, then the columns y = 0 .. Y-1 and y = Y-1 .. 0 (on a transposed copy
of the coefficients). A sweep updates one line at a time from the current values of its two neighbouring
lines (in place, ``lax.fori_loop``), the cells within the line together (Jacobi). A sweep along +x therefore
carries the solution along every path whose steps all have dx = +1 (three of the eight directions); the
four sweeps cover every straight stretch of a path, and a round carries it around the turns met in the
sweep order. Shortest paths in a room turn a few times, so a few rounds converge (``lax.while_loop``: until
nothing changes, or the change is below the tolerance).

Every operation is elementwise within a line and per line along the sweep, and blocked cells have zero
(linear) or infinite (min-plus) couplings: a room padded with blocked cells on its high-x / high-y sides gets
bit-identical values in its own cells (batches of rooms of different sizes, ``tests/test_determinism``).
Under ``vmap`` the loops run as one program for the whole batch (the while loop until every member has
converged, each member frozen at its own convergence).
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

__all__ = ["minplus_solve", "linear_solve", "softmin_rounds"]

# in a line update along +x: the predecessor v - d_k lies in line x - 1 (dx = +1), x + 1 (dx = -1) or in the
# line itself (dx = 0), shifted by dy along the line; (k, dy) per group, k as in grid.OFFSETS
_FROM_LOW = ((0, 0), (1, 1), (7, -1))
_FROM_HIGH = ((4, 0), (3, 1), (5, -1))
_FROM_SAME = ((2, 1), (6, -1))
# swapping x and y maps direction k = (dx, dy) to (dy, dx): an involution
_SWAP = (2, 1, 0, 7, 6, 5, 4, 3)


def _shift(a, dy, fill):
    """b[..., y, s] = a[..., y - dy, s] (dy in -1, 0, 1), out of range -> fill."""
    if dy == 0:
        return a
    Y = a.shape[-2]
    pad = jnp.full(a.shape[:-2] + (1, a.shape[-1]), fill, a.dtype)
    if dy > 0:
        return jnp.concatenate([pad, lax.slice_in_dim(a, 0, Y - 1, axis=a.ndim - 2)], a.ndim - 2)
    return jnp.concatenate([lax.slice_in_dim(a, 1, Y, axis=a.ndim - 2), pad], a.ndim - 2)


def _linear_line(a, b, lo, cur, hi):
    x = b
    for nb, ks in ((lo, _FROM_LOW), (hi, _FROM_HIGH), (cur, _FROM_SAME)):
        for k, dy in ks:
            x = x + a[k] * _shift(nb, dy, 0.0)
    return x


def _minplus_line(a, b, lo, cur, hi):
    inf = jnp.asarray(jnp.inf, b.dtype)
    x = jnp.minimum(b, cur)
    for nb, ks in ((lo, _FROM_LOW), (hi, _FROM_HIGH), (cur, _FROM_SAME)):
        for k, dy in ks:
            x = jnp.minimum(x, _shift(nb, dy, inf) + a[k])
    return x


def _softmin_line(T):
    """Log-domain soft-min update x(v) = -T log(exp(-b / T) + sum_k exp(-(x(v - d_k) + a_k) / T))."""
    def line(a, b, lo, cur, hi):
        inf = jnp.asarray(jnp.inf, b.dtype)
        terms = [b] + [_shift(nb, dy, inf) + a[k] for nb, ks in ((lo, _FROM_LOW), (hi, _FROM_HIGH),
                                                                  (cur, _FROM_SAME)) for k, dy in ks]
        m = terms[0]
        for t in terms[1:]:
            m = jnp.minimum(m, t)
        s = sum(jnp.exp((m - t) / T) for t in terms)
        return jnp.minimum(m - T * jnp.log(s), cur)
    return line


def _sweep(xp, a, b, reverse, line):
    """One sweep over the lines (axis -3); xp [..., X + 2, Y, S] with a padding line at each end."""
    ax = xp.ndim - 3
    X = b.shape[-3]

    def body(j, xp):
        i = X - 1 - j if reverse else j
        rows = lax.dynamic_slice_in_dim(xp, i, 3, axis=ax)
        lo, cur, hi = (lax.index_in_dim(rows, t, axis=ax, keepdims=False) for t in range(3))
        new = line(lax.dynamic_index_in_dim(a, i, axis=a.ndim - 3, keepdims=False),
                   lax.dynamic_index_in_dim(b, i, axis=b.ndim - 3, keepdims=False), lo, cur, hi)
        return lax.dynamic_update_index_in_dim(xp, new, i + 1, axis=ax)

    return lax.fori_loop(0, X, body, xp)


def _pad(x, fill):
    return jnp.pad(x, [(0, 0)] * (x.ndim - 3) + [(1, 1), (0, 0), (0, 0)], constant_values=fill)


def _unpad(xp):
    return lax.slice_in_dim(xp, 1, xp.shape[-3] - 1, axis=xp.ndim - 3)


def _swap_xy(x):
    return jnp.swapaxes(x, -3, -2)


def _to_lines(x):
    """[..., S, X, Y] -> [..., X, Y, S]."""
    return jnp.moveaxis(x, -3, -1)


def _from_lines(x):
    return jnp.moveaxis(x, -1, -3)


class _System:
    """Coefficients in both line layouts: along x ([8, ..., X, Y, S]) and along y ([8, ..., Y, X, S])."""

    def __init__(self, a, b, line, fill):
        self.a = _to_lines(a)
        self.aT = _swap_xy(jnp.stack([self.a[k] for k in _SWAP]))
        self.b = _to_lines(b)
        self.bT = _swap_xy(self.b)
        self.line, self.fill = line, fill

    def round(self, x):
        """One round (+x, -x, +y, -y sweeps) on x [..., X, Y, S] (unpadded)."""
        xp = _pad(x, self.fill)
        xp = _sweep(_sweep(xp, self.a, self.b, False, self.line), self.a, self.b, True, self.line)
        xp = _pad(_swap_xy(_unpad(xp)), self.fill)
        xp = _sweep(_sweep(xp, self.aT, self.bT, False, self.line), self.aT, self.bT, True, self.line)
        return _swap_xy(_unpad(xp))


def minplus_solve(a, b, cap, max_rounds=1000):
    """Least fixed point below ``cap`` of x = min(b, min_k x(v - d_k) + a_k): exact shortest-path distances
    from the sources in ``b`` [..., S, X, Y] (0 at a source, ``cap`` elsewhere) with step costs ``a``
    [8, ..., S or 1, X, Y]; values are clipped to ``cap``. Rounds until nothing changes (at most
    ``max_rounds``)."""
    b = jnp.minimum(b, cap)
    sy = _System(a, b, _minplus_line, jnp.inf)

    def cond(s):
        it, _, changed = s
        return changed & (it < max_rounds)

    def body(s):
        it, x, _ = s
        xn = jnp.minimum(sy.round(x), cap)
        return it + 1, xn, jnp.any(xn != x)

    _, x, _ = lax.while_loop(cond, body, (jnp.int32(0), sy.b, jnp.bool_(True)))
    return _from_lines(x)


def softmin_rounds(a, b, x0, T, cap, n=1):
    """``n`` rounds of the log-domain soft-min update x(v) = softmin_T(b(v), x(v - d_k) + a_k(v)) from an
    upper bound x0 (values only decrease; clipped to ``cap``): the exp domain's first reference, free of its
    range limit (the tied shortest paths of a 128 x 128 grid alone weigh e^86 relative to the hard
    distances). Shapes as in ``minplus_solve``."""
    sy = _System(a, jnp.minimum(b, cap), _softmin_line(T), jnp.inf)
    x = lax.fori_loop(0, n, lambda _, x: jnp.minimum(sy.round(x), cap), jnp.minimum(_to_lines(x0), cap))
    return _from_lines(x)


def linear_solve(a, b, x0, err_fn, tol, max_rounds=200):
    """x = b + A x, (A x)(v) = sum_k a_k(v) x(v - d_k), by rounds from x0 [..., S, X, Y] until
    ``err_fn(new, old) <= tol`` (at most ``max_rounds``; err_fn gets [..., X, Y, S] arrays, reduces to a
    scalar). Returns (x, rounds)."""
    sy = _System(a, b, _linear_line, 0.0)

    def cond(s):
        it, _, err = s
        return (it < max_rounds) & (err > tol)

    def body(s):
        it, x, _ = s
        xn = sy.round(x)
        return it + 1, xn, err_fn(xn, x)

    n, x, _ = lax.while_loop(cond, body, (jnp.int32(0), _to_lines(x0), jnp.asarray(jnp.inf, b.dtype)))
    return _from_lines(x), n

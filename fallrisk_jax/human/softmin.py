"""Soft-min Bellman solver of the path model and its implicit gradients (custom VJPs at the fixed point).

Numerics
--------
Everything runs on device, jit- and vmap-compatible (no host callback, no sort). The exact (hard) distances
come from a min-plus fixed point (``grid.hard_distances``: raster sweeps until nothing changes). The soft
distances are a linear system in the exp domain relative to a reference r, E = exp(-(V - r) / T),
E = b + A E, solved by alternating raster Gauss-Seidel sweeps (``sweep.linear_solve``: +x, -x, +y, -y per
round; each sweep carries the solution along every path whose steps all advance along its axis, so a few
rounds converge, and no exp runs inside the sweeps). The reference is one log-domain soft-min round from the
hard distances (relative to the hard distances themselves the tied shortest paths of a 128 x 128 grid make E
reach e^86, at the float32 limit); E starts at 1 and grows monotonically until no V changes by more than
``tol``. The sweep order only sets the speed, not the fixed
point of the full all-paths recursion. The flow solves (expected visits) are linear systems of the same form
solved by the same sweeps (``primary_field``'s forward sweeps them as the transpose of the soft system:
``human/flows.py``).
Gradients never go through the iterations: the soft distances carry a custom VJP at the fixed point (one
linear adjoint solve with the soft-min policy), and the expected-visit flow is a linear solve with its own
custom VJP, so ``primary_field`` is itself differentiable in ``T`` and ``grid.cost``.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax

from fallrisk_jax.human.grid import BIG, OFFSETS, OPPOSITE, _shift, _shifted_all
from fallrisk_jax.human.sweep import (
    interior,
    linear_lines,
    linear_solve,
    minplus_lines,
    pad_interior,
    softmin_lines,
    to_lines,
)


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
# soft distances in the exp domain, relative to a reference r (raster sweeps, ``sweep.linear_solve``)
# ----------------------------------------------------------------------------------------------------------
# E(v) = exp(-(V(v) - r(v)) / T) obeys the linear system E = b + A E with
# A_k(v) = exp(-(r(v - d_k) + c_k(v) - r(v)) / T), b(v) = exp(-(srcc(v) - r(v)) / T): the sweeps need no exp.
# The reference only scales the unknowns (Gauss-Seidel iterates are the same for any r); it keeps E in range.
# The reference is the result of one log-domain round (``sweep.softmin_rounds``, 9 exp per cell and sweep)
# from the hard distances D: relative to D itself the tied shortest paths of a 128 x 128 grid weigh e^86, at
# the float32 limit. That round already carries most of the path entropy and is an upper bound, so E starts
# at 1, grows monotonically and stays O(1) while the remaining rounds converge.


def soft_system(c, T, srcc, tol, max_rounds):
    """The soft distances from per-direction costs ``c`` [8, X, Y] and the source term ``srcc`` [S, X, Y],
    in the padded line layout (``sweep.to_lines``) of the solvers: returns ``(V, A, b, E, reach)``.

    V [X, Y, S] the soft distances (BIG off the reachable set); A (a tuple of the 8 directions' [X + 2,
    Y + 2, S]) and b the exp-domain system E = b + A E relative to the reference r (zero off the reachable
    set and on the padding), E its solution (padded, 0 on the padding), reach [X, Y, S]. Hard distances by
    min-plus sweeps, one log-domain round from them for r, then exp-domain rounds until no V changes by more
    than tol (at most max_rounds).
    No gradient (``_soft_solve`` adds the implicit one)."""
    dtype = c.dtype
    big = jnp.asarray(BIG, dtype)
    cl = to_lines(jnp.minimum(c, big)[:, None], jnp.inf)                  # [8, Xp, Yp, 1], shared
    bl = to_lines(jnp.minimum(srcc, big), jnp.inf)
    D = minplus_lines(cl, bl)
    reach = interior(D) < BIG / 2
    r = softmin_lines(cl, bl, D, T)                # D: BIG off the reachable set, inf on the padding
    r = jnp.where(reach, interior(r), big)

    # A_k computed directly in the padded layout (0 on the padding, where r is big), one array a direction:
    # no stacked or padded copy; the column sweeps read the same arrays in place (no transposed grid's)
    X, Y = r.shape[-3], r.shape[-2]
    rpp = jnp.pad(r, [(2, 2), (2, 2), (0, 0)], constant_values=big)
    rp = rpp[1:-1, 1:-1]
    A = tuple(jnp.where(rp < big, jnp.exp(-jnp.minimum(
        rpp[1 - dx:3 - dx + X, 1 - dy:3 - dy + Y] + cl[k] - rp, big) / T), 0.0)
        for k, (dx, dy) in enumerate((int(o[0]), int(o[1])) for o in OFFSETS))
    bp = jnp.where(rp < big, jnp.exp(-jnp.minimum(bl - rp, big) / T), 0.0)
    tiny = jnp.asarray(1e-30, dtype)
    huge = jnp.asarray(jnp.finfo(dtype).max / 16, dtype)

    def err(new, old):            # max |dV| = T max |d log E| (E grows monotonically from a lower bound)
        return T * jnp.max(jnp.abs(new - old) / jnp.maximum(new, tiny))

    E, _ = linear_lines(A, bp, pad_interior(reach.astype(dtype), 0.0), err, tol, max_rounds)
    V = jnp.where(reach, r - T * jnp.log(jnp.clip(interior(E), tiny, huge)), big)
    return V, A, bp, E, reach


def _soft_fixed_point(c, T, srcc, tol, max_rounds):
    """Soft distances [S, X, Y] (``soft_system``)."""
    return jnp.moveaxis(soft_system(c, T, srcc, tol, max_rounds)[0], -1, -3)


def _lin_iterate(Pw, h, rtol, max_rounds=200):
    """mu = h + Pw mu, (Pw mu)(v) = sum_k Pw_k(v) mu(v - d_k); Pw: [8, S, X, Y]. Rounds of raster sweeps from
    mu = h until the max change relative to max |mu| drops below rtol."""

    def err(new, old):
        return jnp.max(jnp.abs(new - old)) / jnp.maximum(jnp.max(jnp.abs(new)), 1e-30)

    return linear_solve(Pw, h, h, err, rtol, max_rounds)[0]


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
def _at_fixed_point(c, T, srcc, V):
    """Identity on the converged V with the implicit VJP of the fixed point V = F(V; c, T)."""
    return V


def _at_fixed_point_fwd(c, T, srcc, V):
    return V, (V, c, T, srcc)


def _at_fixed_point_bwd(res, Vbar):
    V, c, T, srcc = res
    P = _pred_weights(V, c, T, srcc)
    Vbar = jnp.where(V < BIG / 2, Vbar, 0.0)
    lam = _lin_solve_T(P, Vbar)
    _, vjp = jax.vjp(lambda c_, T_: _jacobi(V, c_, T_, srcc), c, T)
    cbar, Tbar = vjp(lam)
    return cbar, Tbar, jnp.zeros_like(srcc), jnp.zeros_like(V)


_at_fixed_point.defvjp(_at_fixed_point_fwd, _at_fixed_point_bwd)


def _soft_solve(c, T, srcc, tol, max_rounds):
    """Soft distances V [S, X, Y], differentiable in c and T at the fixed point."""
    V = _soft_fixed_point(lax.stop_gradient(c), lax.stop_gradient(T), srcc, tol, max_rounds)
    return _at_fixed_point(c, T, srcc, V)


# ----------------------------------------------------------------------------------------------------------
# linear solves mu = h + P mu, (P mu)(v) = sum_k P_k(v) mu(v - d_k);  P: [8, S, X, Y]
# ----------------------------------------------------------------------------------------------------------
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


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def _lin_solved(P, h, mu, rtol=2e-6):
    """The solution ``mu`` of mu = h + P mu, already computed elsewhere, with ``_lin_solve``'s VJP."""
    return mu


def _lin_solved_fwd(P, h, mu, rtol=2e-6):
    return mu, (P, mu)


def _lin_solved_bwd(rtol, res, mubar):
    Pbar, hbar = _lin_solve_bwd(rtol, res, mubar)
    return Pbar, hbar, jnp.zeros_like(res[1])


_lin_solved.defvjp(_lin_solved_fwd, _lin_solved_bwd)


def _lin_solve_T(P, g, rtol=2e-6):
    """lam = g + P^T lam (the flow from the targets back toward the source)."""
    return _lin_solve(_transpose_weights(P), g, rtol)

"""Expected-visit flows summed over sources, on device: the forward pass of ``paths.primary_field``.

The flow of the trips from a source s is lam = g + P^T lam, P the soft-min policy of the converged soft
distances (``softmin._pred_weights``). In the exp domain of ``softmin.soft_system`` (E = b + A E relative to
the reference r) the policy needs no exp: P_k(v) = A_k(v) E(v - d_k) / s(v), s = b + A E (= E at the fixed
point). With lam = s y the flow solve is the *transpose* of the soft system, y(u) = g(u) / s(u) + (E / s)(u)
sum_k A_k(u + d_k) y(u + d_k), swept from the same stored coefficients (``sweep.linear_lines(transpose=
True)``): no policy array, no transposed copy, no layout change between the two solves. Gauss-Seidel on the
scaled unknowns y gives the same iterates as on lam (a diagonal scaling), and the convergence test is on
lam = s y as before. The steps' inflow is P_k(v) lam(v) = A_k(v) E(v - d_k) y(v).

Gradients: ``flow_sums`` is a custom VJP. Its forward is the fast path above; its backward differentiates
the policy form (``softmin._pred_weights`` from the converged V with the implicit fixed-point VJP, the flow
as the already solved ``softmin._lin_solved`` with the linear-solve VJP), so gradients are those of the
plain formulation, at the fixed points, never through the sweeps.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from fallrisk_jax.human.grid import BIG, _shifted_all
from fallrisk_jax.human.softmin import (
    _at_fixed_point,
    _lin_solved,
    _pred_weights,
    _transpose_weights,
    soft_system,
)
from fallrisk_jax.human.sweep import interior, linear_lines, neighbours, pad_interior

__all__ = ["flow_sums"]


def _targets(V, reach, srcc, tgt, half):
    """Target weights g: 1 / V_s(t) for t != s (half-trip), else ``tgt`` on the reachable set."""
    if half:
        ok = reach & (srcc > 0) & (V > 0)
        return jnp.where(ok, 1.0 / jnp.where(ok, V, 1.0), 0.0)
    return jnp.where(reach, tgt, 0.0).astype(V.dtype)


def _sums(w, visits, inflow, V, reach, g, at_src, half):
    """Weighted sums over the sources (axis 0 of ``visits`` [S, X, Y]; inflow [8, S, X, Y]): (visits [X, Y],
    inflow [8, X, Y], trips). Trips: the reachable targets (half-trip) or the target weights g."""
    if half:
        Vr = jnp.where(reach, V, 0.0)
        visits = 2.0 * Vr * visits + at_src
        inflow = inflow * (Vr[None] + jnp.stack(_shifted_all(Vr, 0.0)))
    trips = jnp.sum(w * jnp.sum(reach if half else g, axis=(1, 2)))
    return jnp.einsum("s,sxy->xy", w, visits), jnp.einsum("s,ksxy->kxy", w, inflow), trips


def _neighbours_int(x):
    """x(v - d_k) [X, Y, S] of an interior line-layout array (0 outside)."""
    return neighbours(pad_interior(x, 0.0))


def _sums_lines(w, lam, inflow, V, reach, g, at_src, half):
    """``_sums`` in the line layout ([X, Y, S], the sources last) with each reduction over the sources fused
    with its elementwise producers (no stacked [8, X, Y, S] inflow, no einsum operands to materialise)."""
    if half:
        Vr = jnp.where(reach, V, 0.0)
        visits = jnp.sum(w * (2.0 * Vr * lam + at_src.astype(V.dtype)), axis=-1)
        Vn = _neighbours_int(Vr)
        inflow = jnp.stack([jnp.sum(w * inflow[k] * (Vr + Vn[k]), axis=-1) for k in range(8)])
        trips = jnp.sum(w * jnp.sum(reach, axis=(0, 1)))
    else:
        visits = jnp.sum(w * lam, axis=-1)
        inflow = jnp.stack([jnp.sum(w * inflow[k], axis=-1) for k in range(8)])
        trips = jnp.sum(w * jnp.sum(g, axis=(0, 1)))
    return visits, inflow, trips


def _fast(c, T, srcc, w, tgt, half, tol, lin_rtol):
    """Forward: (sums, (V, lam) in [S, X, Y] for the backward)."""
    V, A, bp, E, reach = soft_system(c, T, srcc, tol, 100)          # line layout [X, Y, S]
    srcl = jnp.moveaxis(srcc, -3, -1)
    tgtl = jnp.moveaxis(jnp.broadcast_to(tgt, srcc.shape), -3, -1)
    Eu = neighbours(E)
    Ai = [interior(a) for a in A]
    s = interior(bp)
    for k in range(8):
        s = s + Ai[k] * Eu[k]
    ok = reach & (s > 0)
    ss = jnp.where(ok, s, 1.0)
    g = _targets(V, reach, srcl, tgtl, half)
    h = jnp.where(ok, g / ss, 0.0)
    rho = jnp.where(ok, interior(E) / ss, 0.0)
    sl = jnp.where(ok, s, 0.0)
    slp = pad_interior(sl, 0.0)

    def err(new, old):
        return jnp.max(slp * jnp.abs(new - old)) / jnp.maximum(jnp.max(slp * jnp.abs(new)), 1e-30)

    hp = pad_interior(h, 0.0)
    y, _ = linear_lines(A, hp, hp, err, lin_rtol, 200, transpose=True, rho=pad_interior(rho, 0.0))
    y = interior(y)
    lam = sl * y
    out = _sums_lines(w, lam, [Ai[k] * Eu[k] * y for k in range(8)], V, reach, g, srcl == 0, half)
    return out, (jnp.moveaxis(V, -1, -3), jnp.moveaxis(lam, -1, -3))


def _policy_form(c, T, srcc, w, tgt, V, lam, half, lin_rtol):
    """The same sums in the policy form, differentiable in c and T (the backward of ``flow_sums``)."""
    V = _at_fixed_point(c, T, srcc, V)
    reach = V < BIG / 2
    g = _targets(V, reach, srcc, jnp.broadcast_to(tgt, srcc.shape), half)
    P = _pred_weights(V, c, T, srcc)
    lam = _lin_solved(_transpose_weights(P), g, lam, lin_rtol)
    inflow = P * lam[None]                                                  # [8, S, X, Y]
    at_src = (srcc == 0).astype(c.dtype)
    return _sums(w, lam, inflow, V, reach, g, at_src, half)


@partial(jax.custom_vjp, nondiff_argnums=(5, 6, 7))
def flow_sums(c, T, srcc, w, tgt, half, tol, lin_rtol):
    """Flows of the trips from the sources of ``srcc`` [S, X, Y] (0 at each source, BIG elsewhere), weighted
    by ``w`` [S]: (visits [X, Y], inflow [8, X, Y], trips).

    c [8, X, Y] step costs, T the temperature. ``half``: the half-trip estimator (``paths._half_trip_sums``:
    targets weighted 1 / V_s(t), visits 2 V_s(v) lam + 1 at the source, steps by the mean V_s of their
    ends); else the plain flow to the targets ``tgt`` ([S, X, Y] or broadcastable: weights on the reachable
    cells). tol / lin_rtol: convergence of the soft distances (absolute) and of the flow (relative).
    Differentiable in c and T (custom VJP, see the module docstring)."""
    return _fast(c, T, srcc, w, tgt, half, tol, lin_rtol)[0]


def _flow_sums_fwd(c, T, srcc, w, tgt, half, tol, lin_rtol):
    out, (V, lam) = _fast(c, T, srcc, w, tgt, half, tol, lin_rtol)
    return out, (c, T, srcc, w, tgt, V, lam)


def _flow_sums_bwd(half, tol, lin_rtol, res, ct):
    c, T, srcc, w, tgt, V, lam = res
    _, vjp = jax.vjp(lambda c_, T_: _policy_form(c_, T_, srcc, w, tgt, V, lam, half, lin_rtol), c, T)
    cbar, Tbar = vjp(ct)
    return cbar, Tbar, jnp.zeros_like(srcc), jnp.zeros_like(w), jnp.zeros_like(tgt)


flow_sums.defvjp(_flow_sums_fwd, _flow_sums_bwd)

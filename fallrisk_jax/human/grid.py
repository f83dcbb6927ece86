"""The floor grid of the path model: 8 step directions, per-direction step costs, exact (hard) distances.

Grid conventions
----------------
* Arrays are ``[X, Y]`` (a batch of sources adds a leading ``S``).
* 8 directions ``k = 0..7`` at ``45 k`` degrees from +x toward +y, offsets ``OFFSETS[k]``.
* A step u -> v = u + d_k costs ``step_len_k * (cost[u] + cost[v]) / 2`` with step_len 1 or sqrt(2), in
  *cell* units (multiply by ``cell_size`` for metres). T is in the same units (one straight step on cost 1
  costs 1). No corner cutting: a diagonal step needs both orthogonal neighbours walkable. Blocked steps cost
  ``BIG`` (finite, so everything stays NaN-free).
* The walk sum diverges for T above ~0.5 (in step-cost units); use T <= 0.3.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

BIG = 1.0e6
OFFSETS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=int)
STEP_LEN = np.where(np.abs(OFFSETS).sum(1) == 2, np.sqrt(2.0), 1.0)
OPPOSITE = (np.arange(8) + 4) % 8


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


def _shifted_all(a, fill, ks=range(8)):
    """[a(v - d_k) for k in ks], padding once (out-of-grid -> fill)."""
    X, Y = a.shape[-2:]
    ap = jnp.pad(a, [(0, 0)] * (a.ndim - 2) + [(1, 1), (1, 1)], constant_values=fill)
    return [ap[..., 1 - OFFSETS[k][0]:1 - OFFSETS[k][0] + X, 1 - OFFSETS[k][1]:1 - OFFSETS[k][1] + Y]
            for k in ks]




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
# exact distances (device: min-plus raster sweeps) and the scipy graph of the same steps (host reference)
# ----------------------------------------------------------------------------------------------------------
def hard_distances(c, sources):
    """Exact shortest-path distances [S, X, Y] from ``sources`` ([S, 2] int; BIG where unreachable): the
    min-plus fixed point D = min(source term, min_k D(v - d_k) + c_k(v)) by raster sweeps on device
    (``sweep.minplus_solve``, until nothing changes; equal to scipy's Dijkstra on ``grid_graph(c)``, tested).
    Jit- and vmap-compatible; no gradient."""
    from fallrisk_jax.human.sweep import minplus_solve

    c = lax.stop_gradient(jnp.asarray(c))
    X, Y = c.shape[1:]
    sources = jnp.asarray(sources, jnp.int32).reshape(-1, 2)
    onehot = (jnp.arange(X)[None, :, None] == sources[:, 0, None, None]) & \
             (jnp.arange(Y)[None, None, :] == sources[:, 1, None, None])
    b = jnp.where(onehot, 0.0, BIG).astype(c.dtype)
    big = jnp.asarray(BIG, c.dtype)
    return minplus_solve(jnp.minimum(c, big)[:, None], b, big)     # the costs broadcast over the sources


def grid_graph(c):
    """Host: direction costs ``c [8, X, Y]`` (``direction_costs``) -> scipy CSR graph over cells ``x * Y + y``
    (blocked steps, cost >= BIG / 2, left out): the independent reference of the tests and the benchmark's
    Dijkstra."""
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

"""The occupancy rasteriser: solids (boxes, cylinders, balls at a yaw) -> voxel occupancy and label grids,
jitted, each solid painted in a window of cells around it (``raster_window``), the solids of a scene in a
few groups of window sizes (``raster_groups``), a chunk's scenes painted in place into one stacked buffer
(``_paint_slot``). Painting takes the maximum of integer codes, so the order and the windows leave the grids
bit for bit those of painting every solid over the whole grid (``tests/test_raster.py``).

Label grid convention: ``-1`` empty, ``0..K-1`` object index, ``K + f`` furniture ``f``.
"""
from __future__ import annotations

import math
from functools import partial
from itertools import combinations
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
BOX, CYLINDER, SPHERE = 0, 1, 2
EMPTY = -1


class Solids(NamedTuple):
    """Occupancy primitives, padded to Q (``valid``)."""

    valid: Array  # [Q] bool
    kind: Array  # [Q] int32 box / cylinder / sphere
    center: Array  # [Q, 3]
    half: Array  # [Q, 3]
    yaw: Array  # [Q]
    label: Array  # [Q] int32
    priority: Array  # [Q] int32 (objects over furniture)


@partial(jax.jit, static_argnames=("n", "dims"))
def _zero_codes(n: int, dims: tuple[int, int, int]) -> Array:
    return jnp.zeros((n,) + tuple(dims), jnp.int32)


@partial(jax.jit, static_argnames=("dims", "window", "windows"), donate_argnums=0)
def _paint_slot(codes: Array, slot: Array, solids: Solids, origin: Array, voxel_size: Array,
                dims: tuple[int, int, int], window: tuple[int, int, int], group: Array | None,
                windows: tuple[tuple[int, int, int], ...] | None) -> Array:
    """``codes [n, X, Y, Z]`` with one scene's solids painted into its (zero) ``slot``, in place (the
    buffer is donated): a chunk's grids are painted where they are stacked, not copied there."""
    if windows is None:
        return _paint(codes, solids, solids.valid, origin, voxel_size, dims, window, slot)
    for g, w in enumerate(windows):
        codes = _paint(codes, solids, solids.valid & (group == g), origin, voxel_size, dims, w, slot)
    return codes


@partial(jax.jit, static_argnames=("dtype",))
def _finish(codes: Array, dtype) -> tuple[Array, Array]:
    """``(occupancy, labels)`` ``[B, X, Y, Z]`` of the painted codes (one pass over the chunk's grids: on
    a CPU, writing them is most of the rasteriser's time)."""
    return _grids(codes, dtype)


def _grids(code: Array, dtype) -> tuple[Array, Array]:
    occ = code > 0
    return occ.astype(dtype), jnp.where(occ, code % CODE_BASE - 2, EMPTY)


# what one more group of solids costs the rasteriser, in painted cells (a scan over every solid row: each
# skipped row is a few microseconds; measured on 10 cm dev rooms)
GROUP_COST_CELLS = 16384
MAX_GROUPS = 3


def _runs(n: int, k: int):
    """Every split of ``range(n)`` into at most ``k`` consecutive runs, as lists of (start, stop)."""
    for m in range(min(n, k)):
        for cuts in combinations(range(1, n), m):
            edges = (0,) + cuts + (n,)
            yield list(zip(edges[:-1], edges[1:], strict=True))


def raster_groups(half: np.ndarray, voxel_size: float, dims: tuple[int, int, int],
                  max_groups: int = MAX_GROUPS) -> tuple[tuple[tuple[int, int, int], ...], np.ndarray]:
    """``(windows, group [q])``: the solids (half extents ``half [q, 3]``) in at most ``max_groups`` groups,
    group ``g`` painted in ``windows[g]`` cells (``raster_window`` of its solids): a cup's window is a few
    hundred cells, a table's tens of thousands. The solids' own windows sorted by size are cut into
    consecutive runs, the cut that paints the fewest cells (each group counted ``GROUP_COST_CELLS``
    more); it depends on the scene alone, and the grids are the same cells as one window for all
    (``tests/test_raster.py``)."""
    q = len(half)
    if q == 0:
        return ((1, 1, 1),), np.zeros(0, np.int32)
    own = _own_windows(half, voxel_size, dims)
    kinds = sorted(set(own), key=lambda w: (math.prod(w), w))
    count = [own.count(w) for w in kinds]
    best = None
    for runs in _runs(len(kinds), max_groups):
        wins = tuple(tuple(max(w[a] for w in kinds[i:j]) for a in range(3)) for i, j in runs)
        cost = sum(math.prod(w) * sum(count[i:j]) for w, (i, j) in zip(wins, runs, strict=True))
        cost += GROUP_COST_CELLS * len(runs)
        if best is None or cost < best[0]:
            best = (cost, wins, runs)
    _, windows, runs = best
    of = {kinds[x]: g for g, (i, j) in enumerate(runs) for x in range(i, j)}
    return windows, np.asarray([of[w] for w in own], np.int32)


def raster_window(half: np.ndarray, voxel_size: float, dims: tuple[int, int, int]) -> tuple[int, int, int]:
    """Cells per axis of the window each solid is painted in: enough for the largest of the solids (half
    extents ``half [q, 3]``) at any yaw, with the margins ``_occupancy`` leaves around a solid (a voxel
    beyond its reach, one more cell for the rounding of its window's start), rounded up to a power of two
    (a few static sizes: a few compiles) and at most the grid."""
    if len(half) == 0:
        return (1, 1, 1)
    r = float(np.max(np.hypot(half[:, 0] + voxel_size, half[:, 1] + voxel_size))) + voxel_size
    hz = float(np.max(half[:, 2])) + voxel_size
    cells = [int(math.ceil(2 * x / voxel_size)) + 3 for x in (r, r, hz)]
    return tuple(min(d, 1 << (c - 1).bit_length()) for c, d in zip(cells, dims, strict=True))


def _own_windows(half: np.ndarray, voxel_size: float, dims: tuple[int, int, int]
                 ) -> list[tuple[int, int, int]]:
    """``raster_window`` of each solid alone (``half [q, 3]``), in one pass."""
    half = np.asarray(half, float)
    r = np.hypot(half[:, 0] + voxel_size, half[:, 1] + voxel_size) + voxel_size
    hz = half[:, 2] + voxel_size
    cells = (np.ceil(2 * np.stack([r, r, hz], 1) / voxel_size).astype(np.int64) + 3).tolist()
    return [tuple(min(d, 1 << (c - 1).bit_length()) for c, d in zip(row, dims, strict=True)) for row in cells]


def _inside_xy(solid_center, solid_half, solid_yaw, kind, xs, ys, pad):
    """``[X, Y]``: does the voxel column's square (half-size ``pad``) overlap the solid's footprint?"""
    dx = xs[:, None] - solid_center[0]
    dy = ys[None, :] - solid_center[1]
    c, s = jnp.cos(solid_yaw), jnp.sin(solid_yaw)
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    box = (jnp.abs(lx) <= solid_half[0] + pad) & (jnp.abs(ly) <= solid_half[1] + pad)
    cyl = lx * lx + ly * ly <= (solid_half[0] + pad * 1.4142135) ** 2  # the square column's half-diagonal
    return jnp.where(kind == BOX, box, cyl)  # a sphere's column test is its disc; _occupancy cuts the ball


def _occupancy(solids: Solids, origin: Array, voxel_size: Array, dims: tuple[int, int, int],
               window: tuple[int, int, int] | None = None, group: Array | None = None,
               windows: tuple[tuple[int, int, int], ...] | None = None):
    if windows is None:
        code = _paint(jnp.zeros(dims, jnp.int32), solids, solids.valid, origin, voxel_size, dims, window)
    else:  # group g's solids in their own window (painting takes the max: the order does not matter)
        code = jnp.zeros(dims, jnp.int32)
        for g, w in enumerate(windows):
            code = _paint(code, solids, solids.valid & (group == g), origin, voxel_size, dims, w)
    return _grids(code, origin.dtype)


CODE_BASE = 1 << 20  # a painted cell's code: priority x CODE_BASE + label + 2


def _paint(code: Array, solids: Solids, paint_it: Array, origin: Array, voxel_size: Array,
           dims: tuple[int, int, int], window: tuple[int, int, int] | None, slot: Array | None = None
           ) -> Array:
    """``code`` with the solids where ``paint_it`` painted in, each in a ``window`` around it (with
    ``slot``: ``code [n, X, Y, Z]``, painted at ``code[slot]``)."""
    window = tuple(dims) if window is None else tuple(min(w, d) for w, d in zip(window, dims, strict=True))
    pad = 0.5 * voxel_size * 0.999
    code_base = jnp.int32(CODE_BASE)
    reach = jnp.asarray([1.0, 1.0, 0.0], origin.dtype)  # the footprint's radius reaches along x and y

    def ball(hit, c, h, xs, ys, zs):
        # a sphere: the voxel cube can overlap the ball only when its centre is within r + the cube's
        # half-diagonal (conservative, as the box and column tests)
        r2 = ((xs[:, None, None] - c[0]) ** 2 + (ys[None, :, None] - c[1]) ** 2
              + (zs[None, None, :] - c[2]) ** 2)
        return hit & (r2 <= (h[0] + pad * 1.7320508) ** 2)

    def paint(code, q):
        c, h, y, k, v, label, p = q
        # the solid is painted in a window of static size around it (``raster_window`` covers any solid of
        # the scene at any yaw); its cell centres are computed as the whole grid's would be, bit for bit
        r = jnp.hypot(h[0] + voxel_size, h[1] + voxel_size) + voxel_size
        lo = c - jnp.where(reach > 0, r, h[2] + voxel_size)
        start = [jnp.clip(jnp.floor((lo[i] - origin[i]) / voxel_size).astype(jnp.int32) - 1, 0,
                          dims[i] - window[i]) for i in range(3)]
        xs, ys, zs = (origin[i] + ((start[i] + jnp.arange(window[i])).astype(origin.dtype) + 0.5) * voxel_size
                      for i in range(3))
        in_xy = _inside_xy(c, h, y, k, xs, ys, pad) & v  # [Wx, Wy]
        in_z = jnp.abs(zs - c[2]) <= h[2] + pad  # [Wz]
        value = p * code_base + label + 2  # > 0; objects (p = 1) win over furniture
        hit = in_xy[:, :, None] & in_z[None, None, :]
        hit = jax.lax.cond(k == SPHERE, ball, lambda hit, c, h, *_: hit, hit, c, h, xs, ys, zs)
        new = jnp.where(hit, value, 0)
        if slot is not None:
            start, size, new = [slot] + start, (1,) + window, new[None]
        else:
            size = window
        old = jax.lax.dynamic_slice(code, start, size)
        return jax.lax.dynamic_update_slice(code, jnp.maximum(old, new), start)

    def body(code, q):  # padding solids (valid False) paint nothing: skipped, as the ball test is for others
        return jax.lax.cond(q[4], paint, lambda code, q: code, code, q), None

    code, _ = jax.lax.scan(body, code, (solids.center, solids.half, solids.yaw, solids.kind, paint_it,
                                        solids.label, solids.priority))
    return code


occupancy_from_solids = jax.jit(_occupancy, static_argnames=("dims", "window", "windows"))
occupancy_from_solids.__doc__ = """Rasterise solids into ``(occupancy [X,Y,Z] float, labels [X,Y,Z] int32)``.

A voxel is occupied when its cube overlaps a solid (conservative, so 2 cm shelf boards survive 5 cm voxels);
objects win over furniture in the label grid. Each solid is painted in a ``window`` of cells around it
(default: the whole grid; ``raster_window`` sizes one for a scene's solids), the same cells at a fraction of
the work; with ``group [Q]`` and ``windows``, solid ``q`` in ``windows[group[q]]`` (``raster_groups``).
Jitted; ``dims``, ``window`` and ``windows`` are static."""

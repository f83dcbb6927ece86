"""Buckets of padded shapes: each input is padded to its own shape rounded up to a few sizes, so a stream of
many inputs compiles a few programs, and what bucket an input lands in depends on that input alone (never on
its batch-mates).

Padding does not change the earthquake and wind numbers (padded objects and surfaces are masked, padded
cells are empty, and the engine's sums run in a fixed order whatever the batch: ``engine.ordered``), bit for
bit (``tests/test_determinism.py``, ``tests/test_batch.py``). The human field
draws its Monte Carlo sources over the padded grid, so its numbers move with the bucket's size (the known
limitation that test names).
"""
from __future__ import annotations

from fallrisk_jax.scene.device import Shapes

K_MIN = 8  # objects: powers of two from 8
NS_MIN = 16  # support surfaces: powers of two from 16
P_MIN = 8  # half-planes per surface: powers of two from 8
Q_MIN = 16  # solids (the rasteriser and the wind's shelter rays): powers of two from 16
# grid cells per axis, in units of grid.round_cells: about x1.5 / x1.33 steps (8 cells: 8, 16, 24, 32, 48,
# 64, 96, 128, 192, ...), so a dimension is padded by at most half of itself
GRID_STEPS = (1, 2, 3)


def pow2(n: int, lo: int) -> int:
    """The smallest power of two >= ``n`` and >= ``lo``."""
    return max(lo, 1 << max(0, n - 1).bit_length())


def grid_size(cells: int, round_cells: int) -> int:
    """``cells`` (a multiple of ``round_cells``) rounded up to the ladder ``round_cells x {1, 2, 3, 4, 6, 8,
    12, 16, ...}``."""
    units = -(-cells // round_cells)
    scale = 1
    while True:
        for s in GRID_STEPS if scale == 1 else (2, 3):
            if s * scale >= units:
                return s * scale * round_cells
        scale *= 2


def bucket(own: Shapes, round_cells: int) -> Shapes:
    """The bucket of a scene whose own padded sizes are ``own`` (``scene.device.needed_shapes``)."""
    return Shapes(K=pow2(own.K, K_MIN), Ns=pow2(own.Ns, NS_MIN), P=pow2(own.P, P_MIN), Q=pow2(own.Q, Q_MIN),
                  grid=tuple(grid_size(c, round_cells) for c in own.grid))


def score_key(s: Shapes, grid: bool = True) -> tuple:
    """The inputs stacked into one chunk share this: every padded size the scoring program's compile
    depends on, the solids' count ``Q`` too (the wind's shelter rays are cast against the solids inside the
    program, ``engine.wind``), and the grid's.

    Without ``grid`` (no field reads the grids: ``engine.pipeline.reads_grid``) nothing is painted, and the
    numbers depend on no padding (the human field's, drawn over the padded grid, would): the key is the
    object and surface tables' sizes, scenes of any grid size share a chunk, and a chunk's solids are
    padded to its largest ``Q`` (``scene.device.stack_tables``). A stream then compiles a program per
    object count and the few ``Q`` its chunks reach (1,000 dev rooms: 2 programs rather than 10; a scoring
    program's trace, lowering and load from the persistent cache cost ~1 s of CPU, padding ``Q`` from 16 to
    64 ~0.2 ms a room)."""
    return (s.K, s.Ns, s.P, s.Q, s.grid) if grid else (s.K, s.Ns, s.P)

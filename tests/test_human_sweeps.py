"""The human field's device solvers against independent references: the raster sweeps (rows, then the
columns read and written in place) against a dense linear solve, for the soft system and its transpose;
the counter-hash cell noise of the stratified sources against scipy's Gumbel distribution."""
import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from fallrisk_jax.human import paths as P
from fallrisk_jax.human import sweep as SW
from fallrisk_jax.human.grid import OFFSETS


def _system(X=7, Y=6, S=2, seed=0):
    """Random nonnegative per-direction couplings [8, X, Y, S] (0 toward the outside, some cells blocked),
    scaled so that the row sums stay below 1 (a convergent system), and a random right-hand side."""
    rng = np.random.default_rng(seed)
    a = rng.random((8, X, Y, S)) * 0.11
    blocked = rng.random((X, Y)) < 0.15
    for k, (dx, dy) in enumerate(OFFSETS):
        for x in range(X):
            for y in range(Y):
                u = (x - dx, y - dy)
                if not (0 <= u[0] < X and 0 <= u[1] < Y) or blocked[x, y] or blocked[u]:
                    a[k, x, y] = 0.0
    b = rng.random((X, Y, S)) * (~blocked)[..., None]
    return a, b


def _dense(a):
    """The matrix M [S, N, N] of (A x)(v) = sum_k a_k(v) x(v - d_k), cells v = x * Y + y."""
    _, X, Y, S = a.shape
    M = np.zeros((S, X * Y, X * Y))
    for k, (dx, dy) in enumerate(OFFSETS):
        for x in range(X):
            for y in range(Y):
                if 0 <= x - dx < X and 0 <= y - dy < Y:
                    M[:, x * Y + y, (x - dx) * Y + y - dy] += a[k, x, y]
    return M


def _err(new, old):
    return jnp.max(jnp.abs(new - old)) / jnp.maximum(jnp.max(jnp.abs(new)), 1e-30)


def test_sweeps_solve_the_linear_system_and_its_transpose():
    a, b = _system()
    X, Y, S = b.shape
    M = _dense(a)
    rho = np.random.default_rng(1).random((X, Y, S)) * 0.9 + 0.1
    ap = tuple(jnp.asarray(SW.pad_interior(jnp.asarray(a[k], jnp.float32), 0.0)) for k in range(8))
    bp = SW.pad_interior(jnp.asarray(b, jnp.float32), 0.0)
    x, n = SW.linear_lines(ap, bp, bp, _err, 1e-7, 200)
    x_t, n_t = SW.linear_lines(ap, bp, bp, _err, 1e-7, 200, transpose=True,
                               rho=SW.pad_interior(jnp.asarray(rho, jnp.float32), 0.0))
    assert 1 < int(n) < 200 and 1 < int(n_t) < 200
    for s in range(S):
        ref = np.linalg.solve(np.eye(X * Y) - M[s], b[..., s].reshape(-1))
        Mt = rho[..., s].reshape(-1)[:, None] * M[s].T                  # (A^T x)(v) scaled by rho(v)
        ref_t = np.linalg.solve(np.eye(X * Y) - Mt, b[..., s].reshape(-1))
        np.testing.assert_allclose(np.asarray(SW.interior(x))[..., s].reshape(-1), ref, rtol=2e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(SW.interior(x_t))[..., s].reshape(-1), ref_t, rtol=2e-5,
                                   atol=1e-6)


def test_sweeps_are_the_same_on_a_transposed_grid():
    # the column sweeps slice the other axis in place: solving the transposed grid (x and y swapped, the
    # directions mirrored) must give the transposed solution
    a, b = _system(X=6, Y=9, S=1, seed=3)
    swap = [list(map(tuple, OFFSETS)).index((int(dy), int(dx))) for dx, dy in OFFSETS]
    at = np.stack([np.swapaxes(a[swap[k]], 0, 1) for k in range(8)])
    bt = np.swapaxes(b, 0, 1)

    def solve(a, b):
        ap = tuple(SW.pad_interior(jnp.asarray(a[k], jnp.float32), 0.0) for k in range(8))
        bp = SW.pad_interior(jnp.asarray(b, jnp.float32), 0.0)
        return np.asarray(SW.interior(SW.linear_lines(ap, bp, bp, _err, 1e-7, 200)[0]))

    np.testing.assert_allclose(np.swapaxes(solve(at, bt), 0, 1), solve(a, b), rtol=1e-5, atol=1e-7)


def test_cell_noise_is_gumbel_independent_of_key_and_grid_size():
    g = np.asarray(P._cell_gumbel(jax.random.PRNGKey(0), 200, 200)).reshape(-1)
    assert stats.kstest(g, stats.gumbel_r.cdf).pvalue > 1e-3
    g1 = np.asarray(P._cell_gumbel(jax.random.PRNGKey(1), 200, 200)).reshape(-1)
    assert abs(np.corrcoef(g, g1)[0, 1]) < 0.02                       # other seeds: other numbers
    grid = g.reshape(200, 200)
    assert abs(np.corrcoef(grid[:, :-1].ravel(), grid[:, 1:].ravel())[0, 1]) < 0.02   # neighbours
    assert abs(np.corrcoef(grid[:-1].ravel(), grid[1:].ravel())[0, 1]) < 0.02
    small = np.asarray(P._cell_gumbel(jax.random.PRNGKey(0), 50, 70))
    np.testing.assert_array_equal(small, grid[:50, :70])             # a padded grid draws the same
    assert np.all(np.isfinite(g))

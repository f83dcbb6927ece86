import jax.numpy as jnp
import numpy as np

from fallrisk_jax.engine.voxels import occupancy_from_points


def _reference(pts, origin, vs, shape):
    edges = [origin[k] + vs * np.arange(shape[k] + 1) for k in range(3)]
    ok = np.isfinite(pts).all(axis=1)
    h, _ = np.histogramdd(pts[ok], bins=edges)
    return np.clip(h, 0, 1).astype(np.float32)


def test_matches_histogramdd_with_out_of_grid_and_nan():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.3, 1.3, size=(5000, 3)) * np.array([2.0, 1.0, 0.5])
    pts[::97] = np.nan
    origin = np.array([0.0, 0.0, 0.0])
    vs, shape = 0.05, (40, 20, 10)
    # keep points away from voxel faces so float rounding cannot flip a bin
    frac = (pts - origin) / vs - np.floor((pts - origin) / vs)
    pts = pts[~((frac < 1e-4) | (frac > 1 - 1e-4)).any(axis=1) | ~np.isfinite(pts).all(axis=1)]
    got = np.asarray(occupancy_from_points(jnp.asarray(pts, jnp.float32), jnp.asarray(origin, jnp.float32), vs,
                                           shape))
    ref = _reference(pts, origin, vs, shape)
    assert got.shape == shape and got.dtype == np.float32
    assert ref.sum() > 100 and ref.sum() < ref.size  # some occupied, some empty
    np.testing.assert_array_equal(got, ref)


def test_padded_rows_are_ignored():
    pts = jnp.array([[0.01, 0.01, 0.01], [0.11, 0.01, 0.01], [0.21, 0.01, 0.01]])
    valid = jnp.array([True, False, True])
    occ = np.asarray(occupancy_from_points(pts, jnp.zeros(3), 0.1, (3, 1, 1), valid=valid))
    np.testing.assert_array_equal(occ[:, 0, 0], [1.0, 0.0, 1.0])


def test_counts_clip_to_one():
    pts = jnp.tile(jnp.array([[0.05, 0.05, 0.05]]), (10, 1))
    occ = np.asarray(occupancy_from_points(pts, jnp.zeros(3), 0.1, (2, 2, 2)))
    assert occ.max() == 1.0 and occ.sum() == 1.0

"""``engine.ordered``: sums in a fixed order. They equal the float64 sum to float32 rounding, differentiate
as sums, and give the same bits for a row alone and vmapped in a batch of any size (XLA's own ``reduce``
orders its additions per program: the reason scores in a batch used to differ by an ulp), and so do the
engine's scores: ``score_batch`` of a batch of 8 equals ``score_jit`` of each scene alone bit for bit."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.engine.ordered import ordered_mean, ordered_sum


@pytest.mark.parametrize("shape,axis", [((7,), -1), ((3, 64), -1), ((5, 16, 4), (1, 2)), ((6, 5, 3), 0),
                                        ((4, 1), 1), ((2, 0), -1), ((3, 5, 7), (0, 2))])
def test_equals_the_float64_sum(shape, axis):
    x = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    want = np.sum(x.astype(np.float64), axis=axis)
    got = np.asarray(ordered_sum(jnp.asarray(x), axis))
    assert got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    if x.size:
        np.testing.assert_allclose(np.asarray(ordered_mean(jnp.asarray(x), axis)),
                                   np.mean(x.astype(np.float64), axis=axis), rtol=1e-5, atol=1e-5)


def test_gradient_is_that_of_a_sum():
    x = jnp.asarray(np.random.default_rng(1).normal(size=(3, 11)), jnp.float32)
    g = jax.grad(lambda x: jnp.sum(ordered_sum(x * x, -1) * jnp.arange(3.0)))(x)
    np.testing.assert_allclose(np.asarray(g), 2 * np.asarray(x) * np.arange(3.0)[:, None], rtol=1e-6)


@pytest.mark.parametrize("n", [24, 64, 100])
def test_a_row_alone_and_in_a_batch_give_the_same_bits(n):
    rng = np.random.default_rng(n)
    rows = rng.lognormal(size=(32, 16, n)).astype(np.float32)
    f = jax.jit(jax.vmap(lambda r: ordered_sum(r * 0.3, -1)))
    batch = np.asarray(f(rows))
    alone = np.stack([np.asarray(f(rows[i:i + 1]))[0] for i in range(0, 32, 7)])
    assert np.array_equal(batch[::7].view(np.int32), alone.view(np.int32))


def test_scores_in_a_batch_are_the_bits_of_scoring_alone():
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene

    from .helpers import SHAPES, ball, box, cup, scene_dict

    cfg = load_config(None, {})
    params = init_params(cfg)
    rng = np.random.default_rng(3)
    scenes = []
    for i in range(8):  # eight different rooms: cups, boxes and balls near the table's edges
        x, y = rng.uniform(-0.55, 0.55), rng.uniform(-0.35, 0.35)
        objs = [cup("c", (x, y), h=float(rng.uniform(0.08, 0.3)), r=float(rng.uniform(0.02, 0.05))),
                box("b", (0.1, 0.05, float(rng.uniform(0.1, 0.35))), (-x, -y),
                    yaw_deg=float(rng.uniform(0, 90)))]
        if i % 2:
            objs.append(ball("s", (x * 0.5, -y), r=0.05))
        # K = 8 object slots: at 4, XLA's own reduce happened to keep the bits; at 8 it did not
        scenes.append(build_scene(parse_scene(scene_dict(objs)), cfg, SHAPES._replace(K=8)))
    fields = ("earthquake", "wind")
    batch = jax.device_get(score_batch(stack_scenes(scenes), params, cfg, fields))
    for i, sc in enumerate(scenes):
        alone = jax.device_get(score_jit(sc, params, cfg, fields))
        for f in fields:
            for name, a, b in zip(alone[f]._fields, alone[f], batch[f], strict=True):
                a, b = np.asarray(a), np.asarray(b)[i]
                assert np.array_equal(a.view(np.int32), b.view(np.int32)), (i, f, name)

"""The engine's shared formulas (``physics.tip_rise``, ``blow_impulse``, ``gyration_per_mass``, the ball's
rolling share) against independent references, and the engine's independence from the Physion experiment."""
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.engine.physics import (
    ball_rolling_speed,
    ball_slide_distance,
    blow_impulse,
    footprint_extent,
    gyration_per_mass,
    tip_rise,
)
from fallrisk_jax.scene.device import BOX, CYLINDER, SPHERE


def test_tip_rise_is_the_com_height_gained_over_the_edge():
    # rotate the COM (at (-d, h) from the edge) about the edge until it is straight above it, step by step
    for d, h in ((0.05, 0.2), (0.3, 0.1), (0.1, 0.1)):
        ang = np.linspace(0.0, np.pi / 2, 200001)
        z = d * np.sin(ang) + h * np.cos(ang)  # COM height while tipping by ang
        assert float(tip_rise(jnp.float32(d), jnp.float32(h))) == pytest.approx(z.max() - h, rel=1e-4)
    assert float(tip_rise(jnp.float32(0.0), jnp.float32(0.3))) == pytest.approx(0.0, abs=1e-7)


def test_blow_impulse_conserves_momentum_with_restitution():
    rng = np.random.default_rng(0)
    for _ in range(10):
        m1, m2, v, e = rng.uniform(0.1, 5.0), rng.uniform(0.1, 5.0), rng.uniform(0.5, 10.0), rng.uniform(0, 1)
        # two free bodies, 1 moving at v onto 2 at rest: momentum conserved, separation speed e v
        A = np.array([[m1, m2], [-1.0, 1.0]])
        v1, v2 = np.linalg.solve(A, [m1 * v, e * v])
        assert float(blow_impulse(m1, v, 1.0 / m2, e)) == pytest.approx(m2 * v2, rel=1e-9)
        assert m1 * (v - v1) == pytest.approx(m2 * v2, rel=1e-9)


def _mc_gyration(shape, half, n=400_000, seed=0):
    """Monte Carlo of a uniform solid: mean of (y^2 + z^2), (x^2 + z^2) about the centre (horizontal axes)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (n, 3)) * half
    if shape == CYLINDER:
        p = p[p[:, 0] ** 2 + p[:, 1] ** 2 <= half[0] ** 2]
    elif shape == SPHERE:
        p = p[np.sum(p ** 2, 1) <= half[0] ** 2]
    x2, y2, z2 = (p ** 2).mean(0)
    return 0.5 * ((y2 + z2) + (x2 + z2))


@pytest.mark.parametrize("shape,half", [(BOX, (0.1, 0.05, 0.2)), (CYLINDER, (0.04, 0.04, 0.15)),
                                        (SPHERE, (0.06, 0.06, 0.06))])
def test_gyration_per_mass_matches_a_sampled_solid(shape, half):
    half = np.asarray(half)
    ref = _mc_gyration(shape, half)
    assert float(gyration_per_mass(np.int32(shape), half)) == pytest.approx(ref, rel=0.01)
    # the same function on jax arrays (the engine) and on numpy ones (host code), vectorised over objects
    codes = np.array([BOX, CYLINDER, SPHERE], np.int32)
    halves = np.tile(half, (3, 1))
    np.testing.assert_allclose(np.asarray(gyration_per_mass(jnp.asarray(codes), jnp.asarray(halves))),
                               gyration_per_mass(codes, halves), rtol=1e-6)


def test_ball_rolling_speed_and_slide_distance_match_an_integrated_sliding_ball():
    v0, mu, g, r, dt = 3.0, 0.2, 9.81, 0.05, 1e-6
    v, w, x = v0, 0.0, 0.0
    while v > w * r:  # friction mu m g decelerates the centre and spins the ball up (I = 2/5 m r^2)
        v -= mu * g * dt
        w += mu * g * r / (0.4 * r * r) * dt
        x += v * dt
    assert float(ball_rolling_speed(v0)) == pytest.approx(v, rel=1e-4)
    assert float(ball_slide_distance(v0, mu, g)) == pytest.approx(x, rel=1e-4)


def test_footprint_extent_is_the_farthest_point_of_the_base():
    rng = np.random.default_rng(2)
    t = np.linspace(0.0, 2 * np.pi, 4001)
    for shape in (BOX, CYLINDER):
        for _ in range(5):
            half, yaw = rng.uniform(0.02, 0.3, 2), rng.uniform(-np.pi, np.pi)
            a = rng.uniform(0, 2 * np.pi, 6)
            u = np.stack([np.cos(a), np.sin(a)], 1)
            if shape == BOX:  # the rectangle's corners, turned by yaw
                sx, sy = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]).T * half[:, None]
                pts = np.stack([np.cos(yaw) * sx - np.sin(yaw) * sy, np.sin(yaw) * sx + np.cos(yaw) * sy], 1)
            else:
                pts = half[0] * np.stack([np.cos(t), np.sin(t)], 1)
            ref = (pts @ u.T).max(0)
            got = np.asarray(footprint_extent(np.int32(shape), jnp.asarray(half), yaw, jnp.asarray(u)))
            np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


def test_engine_and_fitting_do_not_import_the_physion_experiment():
    code = ("import sys; import fallrisk_jax.engine.pipeline, fallrisk_jax.engine.fields, "
            "fallrisk_jax.engine.params, fallrisk_jax.fitting.calibrate, fallrisk_jax.fitting.sensitivity; "
            "from fallrisk_jax.engine.fields import get_field; get_field('earthquake'); "
            "print([m for m in sys.modules if m.startswith('fallrisk_jax.physion')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"

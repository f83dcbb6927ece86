"""Stage 5's footprint (perception.shapes, complete.trim_footprint): an upright cylinder's axis and radius
from the visible arc of its side, against scipy's least-squares circle and the true radius of noisy
synthetic cylinders; boxes seen at two faces are not taken for cylinders; the trimmed footprint of a noisy
box is closer to the true one than the hull of all its points; on a rendered room of ../shared/data/oracle_dev
the radii of its cylinders against the scene's own."""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from fallrisk_jax.perception.complete import trim_footprint
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _min_area_rect
from fallrisk_jax.perception.shapes import cylinder, fit_circle, layer_share

CFG = PerceptionConfig()
DEV = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "oracle_dev"


def _arc(c, r, deg0, deg1, h, noise, rng, n=600, eye=None):
    """Side points of an upright cylinder (axis at c, radius r, height h on z = 0) over the angles deg0-deg1,
    displaced by Gaussian depth noise along the ray from ``eye`` (radially without one)."""
    a = np.radians(rng.uniform(deg0, deg1, n))
    z = rng.uniform(0.0, h, n)
    q = np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a), z]
    d = q - (eye if eye is not None else np.c_[c[0], c[1], 0.0] + np.c_[0, 0, 1.0] * z[:, None])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return q + rng.normal(0.0, noise, (n, 1)) * d


def test_fit_circle_is_scipy_least_squares():
    rng = np.random.default_rng(0)
    xy = _arc((0.3, -0.2), 0.05, -60, 120, 0.1, 0.003, rng)[:, :2]
    cx, cy, r, res = fit_circle(xy)

    def f(v):
        return np.linalg.norm(xy - v[:2], axis=1) - v[2]

    ref = least_squares(f, x0=[xy[:, 0].mean(), xy[:, 1].mean(), 0.1]).x
    assert np.allclose([cx, cy, r], ref, atol=1e-6)
    assert np.allclose(res, f(ref), atol=1e-6)
    assert fit_circle(np.c_[np.linspace(0, 1, 10), np.zeros(10)]) is None  # collinear: no circle


@pytest.mark.parametrize("r,noise,span", [(0.035, 0.002, 180), (0.05, 0.008, 200), (0.07, 0.012, 300)])
def test_cylinder_radius_from_its_visible_arc(r, noise, span):
    """A bottle, a vase seen from one or several sides at 2-12 mm depth noise: the radius within 15 % and
    the axis within a third of r."""
    rng = np.random.default_rng(1)
    eye = np.array([2.0, 0.0, 1.5])
    q = _arc((0.0, 0.0), r, 180 - span / 2, 180 + span / 2, 0.25, noise, rng, eye=eye) * [-1, 1, 1]
    out = cylinder(q, 0.0, noise, CFG)
    assert out is not None
    cx, cy, rr, _ = out
    assert abs(rr - r) < 0.15 * r
    assert math.hypot(cx, cy) < r / 3


@pytest.mark.parametrize("sx,sy,noise", [(0.07, 0.19, 0.003), (0.12, 0.12, 0.002), (0.19, 0.25, 0.004)])
def test_boxes_are_not_cylinders(sx, sy, noise):
    """Two faces of a box (a cereal box, a cube, a book), seen at a corner: not a cylinder."""
    rng = np.random.default_rng(2)
    n = 400
    t = rng.uniform(0, 1, n)
    z = rng.uniform(0, 0.2, n)
    face1 = np.c_[t * sx - sx / 2, np.full(n, -sy / 2), z]
    face2 = np.c_[np.full(n, -sx / 2), t * sy - sy / 2, z]
    q = np.concatenate([face1, face2])
    q[:, :2] += rng.normal(0, noise, (2 * n, 2))
    assert cylinder(q, 0.0, noise, CFG) is None


def test_trimmed_footprint_is_closer_to_the_box():
    """A 10 x 20 cm box's four sides, 300 points each, with 1 cm noise: the rectangle of the trimmed points
    reaches under 2 sigmas past each true side, that of all points the extreme of 300 Gaussian samples,
    about 2.9 sigmas (over 2.5 each side)."""
    rng = np.random.default_rng(3)
    n = 300
    sides = [np.c_[rng.uniform(-.05, .05, n), np.full(n, y)] for y in (-.1, .1)] + \
        [np.c_[np.full(n, x), rng.uniform(-.1, .1, n)] for x in (-.05, .05)]
    xy = np.concatenate(sides) + rng.normal(0, 0.01, (4 * n, 2))
    _, _, ax, ay, _ = _min_area_rect(xy)
    _, _, tx, ty, _ = _min_area_rect(xy[trim_footprint(xy, 2.0)])
    assert min(ax, ay) > 0.1 + 0.05 and max(ax, ay) > 0.2 + 0.05
    assert 0.1 < min(tx, ty) < 0.1 + 0.04 and 0.2 < max(tx, ty) < 0.2 + 0.04
    assert trim_footprint(xy, 0.0).all()


def test_one_flat_layer_is_not_a_cylinders_side():
    """The side band of an upright cylinder spreads over its heights; the top of a low object inside the band
    (a book lying at the foot of a taller segment) is one layer (oracle_dev2 scene_08's book on a bottom
    board was taken for a 22 cm cylinder: 95 % of its side points in one slab)."""
    rng = np.random.default_rng(6)
    side = _arc((0, 0), 0.04, 0, 200, 0.15, 0.002, rng)
    assert layer_share(side[:, 2], 2 * 0.002 + CFG.voxel) < 0.2 < CFG.cyl_max_layer
    assert cylinder(side, 0.0, 0.002, CFG) is not None
    top = np.c_[rng.uniform(-.1, .1, 400), rng.uniform(-.1, .1, 400), rng.normal(0.04, 0.002, 400)]
    assert layer_share(top[:, 2], 2 * 0.002 + CFG.voxel) > 0.9 > CFG.cyl_max_layer


@pytest.mark.slow
@pytest.mark.skipif(not (DEV / "scans" / "scene_01.ply").exists(), reason="needs ../shared/data/oracle_dev")
def test_rendered_cylinders_radii():
    """dev scene_01 (mugs, bottles, cubes): the scene's cylinders found are mostly reported as cylinders,
    with the scene's radius within 5 mm (median) and 2 cm (each; a cube may read as a cylinder: at 1-2 cm of
    depth noise its corners are not resolved)."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.scene.spec import load_scene_json

    truth = load_scene_json(DEV / "scenes" / "scene_01.json")
    spec, _ = perceive(load_input(DEV / "scans" / "scene_01.ply"))
    tc = np.array([o.com for o in truth.objects])
    n_cyl, n_ok, errs = 0, 0, []
    for o in spec.objects:
        c = spec.to_input(np.array(o.com))[0]
        k = int(np.argmin(np.linalg.norm(tc - c, axis=1)))
        if np.linalg.norm(tc[k] - c) > 0.08:
            continue
        t = truth.objects[k]
        if t.shape == "cylinder":
            n_cyl += 1
            n_ok += o.shape == "cylinder"
            if o.shape == "cylinder":
                errs.append(abs(o.size[0] / 2 - t.size[0] / 2))
    assert n_cyl >= 3 and n_ok >= 0.6 * n_cyl
    # the boxes around the same points were 20 % too wide (a median 9 mm on the dev rooms' cylinders)
    assert np.median(errs) < 0.005 and max(errs) < 0.02, errs

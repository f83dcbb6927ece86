"""Physics against closed forms: eq. 5-6, barriers, exit distances, pulses, released energy."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from fallrisk_jax.config import load_config
from fallrisk_jax.engine import physics as ph
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene

from .helpers import ball, box, cup, scene_dict

G = 9.81


def test_eq6_equal_masses_gives_half_m_u2():
    wt, wr = ph.impact_work(jnp.float32(2.0), jnp.float32(1.5), jnp.float32(2.0), 0.0, 1.0, 1.0)
    assert float(wt) == pytest.approx(0.5 * 2.0 * 1.5 ** 2, rel=1e-6)
    assert float(wr) == 0.0


@pytest.mark.parametrize("m1,m2,u", [(0.5, 0.3, 2.0), (1.8, 5.0, 1.2), (4.0, 0.05, 3.0)])
def test_eq6_general_masses(m1, m2, u):
    wt, _ = ph.impact_work(m1, u, m2, 0.0, 1.0, 1.0)
    assert float(wt) == pytest.approx(2 * m1 ** 2 * m2 * u ** 2 / (m1 + m2) ** 2, rel=1e-5)
    # restitution e: v2 = (1 + e) m1 u / (m1 + m2)
    wt_e, _ = ph.impact_work(m1, u, m2, 0.0, 1.0, 0.3)
    assert float(wt_e) == pytest.approx(0.5 * m2 * (1.3 * m1 * u / (m1 + m2)) ** 2, rel=1e-5)


def test_impact_split_conserves_the_free_body_impulse():
    m1, u, m, lever, inertia, e = 1.0, 2.0, 0.8, 0.05, 0.002, 1.0
    wt, wr = ph.impact_work(m1, u, m, lever, inertia, e)
    # impulse J from the effective mass at the contact point, then v = J/m, w = J lever / I
    m_eff = 1 / (1 / m + lever ** 2 / inertia)
    j = 2 * u / (1 / m1 + 1 / m_eff)
    assert float(wt) == pytest.approx(j ** 2 / (2 * m), rel=1e-5)
    assert float(wr) == pytest.approx((j * lever) ** 2 / (2 * inertia), rel=1e-5)
    # an elastic blow conserves kinetic energy: limb's loss = object's gain
    v1 = u - j / m1
    assert 0.5 * m1 * (u ** 2 - v1 ** 2) == pytest.approx(float(wt + wr), rel=1e-5)


@pytest.mark.parametrize("a,ac,T", [(4.9, 2.6, 0.2), (9.0, 1.0, 0.1), (3.0, 2.99, 0.3), (2.0, 3.0, 0.2)])
def test_pulse_excess_velocity_matches_quadrature(a, ac, T):
    ref, _ = quad(lambda t: max(a * math.sin(math.pi * t / T) - ac, 0.0), 0, T, limit=200)
    assert float(ph.pulse_excess_velocity(jnp.float32(a), jnp.float32(ac), jnp.float32(T))) == \
        pytest.approx(ref, rel=1e-3, abs=1e-6)


def test_pulse_gradient_at_and_above_threshold():
    """d/da of the excess velocity is (2T/pi) sqrt(1 - (a_c/a)^2): 0 at the threshold (no NaN from the
    square root), and that closed form above it."""
    T, ac = 0.2, 2.0
    grad = jax.grad(lambda a: ph.pulse_excess_velocity(a, ac, T))
    assert float(grad(jnp.float32(ac))) == pytest.approx(0.0, abs=1e-6)
    for a in (2.4, 5.0):
        assert float(grad(jnp.float32(a))) == pytest.approx(2 * T / math.pi * math.sqrt(1 - (ac / a) ** 2),
                                                            rel=1e-4)


def _geom(objects, furniture=None):
    cfg = load_config()
    spec = parse_scene(scene_dict(objects, furniture))
    scene = build_scene(spec, cfg)
    params = init_params(cfg)
    g = ph.object_geometry(scene, params, cfg.physics.n_directions)
    return spec, g, ph.barriers(g, G), ph.release(g, G, cfg.risk.length_softness_m)


def test_box_barriers_closed_form():
    # a 0.1 x 0.2 x 0.3 box at the centre of a 1.2 x 0.8 table; direction 0 is +x, direction 4 is +y
    spec, g, b, r = _geom([box("b", [0.1, 0.2, 0.3])])
    m = 700 * 0.1 * 0.2 * 0.3
    assert float(g.mass[0]) == pytest.approx(m, rel=1e-5)
    assert float(b.tip[0, 0]) == pytest.approx(m * G * (math.hypot(0.05, 0.15) - 0.15), rel=1e-4)
    assert float(b.tip[0, 4]) == pytest.approx(m * G * (math.hypot(0.10, 0.15) - 0.15), rel=1e-4)
    assert float(b.slide[0, 0]) == pytest.approx(0.6 * m * G * 0.6, rel=1e-4)
    assert float(b.slide[0, 4]) == pytest.approx(0.6 * m * G * 0.4, rel=1e-4)
    # diagonal: the ray from the COM leaves the base through the nearer face, d = 0.05 / cos(22.5 deg)
    assert float(g.d_tip[0, 2]) == pytest.approx(0.05 / math.cos(math.radians(45)), rel=1e-4)
    # leaving the table toward +x it falls to the floor: release m g (z_com - rest height)
    assert float(r.fall[0, 0]) == pytest.approx(m * G * (0.75 + 0.15 - 0.05), rel=1e-4)
    # toppling in place releases m g (h - d)
    assert float(r.topple[0, 0]) == pytest.approx(m * G * (0.15 - 0.05), rel=1e-4)


def test_exit_distance_centre_edge_corner():
    objs = [cup("c0", (0, 0)), cup("c1", (0.5, 0)), cup("c2", (0.5, 0.3))]
    _, g, b, _ = _geom(objs)
    s = np.asarray(g.s_exit)
    assert s[0, 0] == pytest.approx(0.6, abs=1e-5) and s[1, 0] == pytest.approx(0.1, abs=1e-5)
    assert s[2].min() < s[1].min() + 1e-6 < s[0].min()
    # the corner cup is close to the edge in two directions, the edge cup in one
    assert (s[2] < 0.2).sum() > (s[1] < 0.2).sum()


def test_drop_height_board_vs_floor():
    shelf = {"name": "shelf", "type": "shelf", "pos": [0, 0], "size": [0.8, 0.3, 1.6],
             "boards": [0.05, 0.8, 1.6], "back": True}
    objs = [cup("high", (0.0, -0.1), "shelf/2"), cup("low", (0.0, -0.1), "shelf/0"),
            cup("flr", (2, 2), "floor")]
    spec, g, b, r = _geom(objs, [shelf])
    fall = np.asarray(r.fall).max(axis=1)
    m = float(g.mass[0])
    assert fall[0] == pytest.approx(m * G * (1.6 + 0.05 - 0.04), rel=1e-3)
    assert fall[1] < 0.1 * fall[0]
    # on the floor nothing can be left: the slide barrier is effectively infinite, off-after-tip is 0
    assert float(np.asarray(b.slide)[2].min()) > 1e3 and float(np.asarray(r.off_after_tip)[2].max()) == 0.0
    # a shelf board's sides and back are walls: only the front (-y) lets objects out
    wall = np.asarray(g.wall)[1]  # the bottom board (the top board at full height is open all round)
    assert wall[0] and wall[4] and wall[8] and not wall[12]


def test_landing_on_a_lower_surface():
    # a cup leaving a high box toward +x lands on a lower table beside it
    furn = [{"name": "hi", "type": "box", "pos": [0, 0], "size": [0.4, 0.4, 1.2]},
            {"name": "lo", "type": "table", "pos": [0.5, 0], "size": [0.6, 0.6], "height": 0.7}]
    _, g, _, _ = _geom([cup("c", (0.15, 0), "hi")], furn)
    assert float(g.drop_z[0, 0]) == pytest.approx(0.7)
    assert float(g.drop_z[0, 8]) == pytest.approx(0.0)


def test_a_ball_has_no_edge_to_tip_about_and_rolls_against_rolling_resistance():
    """A 0.1 m ball 0.3 m from the table's +x edge (0.4 m from the +y edge): a solid ball's inertia 2/5 m r^2
    and mobility m / (m + I / r^2) = 5/7; its barrier toward an edge is c_rr m g s, with c_rr the config's
    rolling resistance (not the 0.6 friction); it cannot tip (barrier FAR m g) nor topple in place; off the
    table its centre drops from 0.85 m to r above the floor."""
    cfg = load_config()
    spec, g, b, r = _geom([ball("g", (0.3, 0.0), r=0.1)])
    m = 700 * 4 / 3 * math.pi * 0.1 ** 3
    c = cfg.physics.rolling_resistance
    assert float(g.mass[0]) == pytest.approx(m, rel=1e-5)
    assert float(g.inertia[0]) == pytest.approx(0.4 * m * 0.1 ** 2, rel=1e-5)
    assert float(g.mobility[0]) == pytest.approx(1 / (1 + 0.4), rel=1e-6)
    assert bool(g.ball[0]) and not bool(g.rolls[0])
    assert float(b.slide[0, 0]) == pytest.approx(c * m * G * 0.3, rel=1e-4)
    assert float(b.slide[0, 4]) == pytest.approx(c * m * G * 0.4, rel=1e-4)
    assert np.all(np.asarray(b.tip[0]) >= 0.99 * ph.FAR * m * G)
    assert np.all(np.asarray(r.topple[0]) == 0.0)
    assert float(r.fall[0, 0]) == pytest.approx(m * G * 0.75, rel=1e-4)


def test_a_toppled_box_lands_along_its_pivot_sides_normal():
    """A standing book (thin along x) 0.069 m from the table's +y edge, its front overhanging: pushed toward
    the +x+y diagonal the ray from its COM leaves the base through its thin +x side, so it turns about that
    side's edge and its COM travels along +x, 0.014 + h past the pivot, far from any edge: it lands on the
    table (tip_reach < 0; measured along the diagonal it would land 3 cm past the edge). Pushed toward +y it
    overhangs: the pivot is the table's edge and it lands off. A cylinder lands along u, as before. (The
    earthquake reads this landing, ``Release.off_after_tip_pivot``; a push that lasts along u keeps
    ``off_after_tip``, measured along u.)"""
    book = box("book", [0.0275, 0.198, 0.2794], at=(0.0, 0.4 - 0.069))
    _, g, _, r = _geom([book, cup("c", (0.0, -0.2))])
    h = 0.2794 / 2
    reach = np.asarray(g.tip_reach)
    diag, ahead = 2, 4  # +x+y diagonal, +y (16 directions)
    along_u = float(g.d_tip[0, diag]) + h - float(g.s_exit[0, diag])
    assert along_u > 0.02 and reach[0, diag] == pytest.approx(0.01375 + h - (0.6 - 0.0), abs=1e-4)
    assert float(r.off_after_tip_pivot[0, diag]) < 1e-6 and float(r.off_after_tip[0, diag]) > 0.99
    assert reach[0, ahead] == pytest.approx(h, abs=1e-4) and float(r.off_after_tip_pivot[0, ahead]) > 0.99
    cyl = np.asarray(g.d_tip[1] + float(g.h[1]) - g.s_exit[1])
    np.testing.assert_allclose(reach[1], cyl, atol=1e-6)

"""Fields and risk: the seed's qualitative observations, the tau -> 0 limit, exposure, quake/wind physics."""
import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.engine import fields as F
from fallrisk_jax.engine.risk import soft_indicator

from .helpers import ball, box, cup, run, scene_dict


@pytest.mark.parametrize("mode,scale", [("ratio", 1.0), ("difference", 0.01)])
def test_soft_indicator_tends_to_the_hard_indicator(mode, scale):
    w = jnp.array([0.0, 0.5, 0.9, 1.1, 2.0, 10.0]) * scale
    b = jnp.full_like(w, 1.0 * scale)
    hard = (w >= b).astype(jnp.float32)
    errs = [float(jnp.max(jnp.abs(soft_indicator(w, b, jnp.float32(t) * scale if mode == "difference"
                                                 else jnp.float32(t), mode) - hard)))
            for t in (0.3, 0.1, 0.01, 0.001)]
    assert errs[-1] < 1e-6 and all(a >= b_ for a, b_ in zip(errs, errs[1:], strict=False))
    assert float(soft_indicator(b, b, jnp.float32(0.01), mode)[0]) == pytest.approx(0.5)


def test_cup_centre_edge_corner():
    d = scene_dict([cup("centre", (0, 0)), cup("edge", (0.57, 0)), cup("corner", (0.57, 0.37))])
    for field, sets in (("earthquake", {"earthquake.pga_g": 1.0}), ("wind", {})):
        r, *_ = run(d, (field,), sets)
        p = {k: v[field][0] for k, v in r.items()}
        assert p["corner"] > p["edge"] > p["centre"], (field, p)
        assert p["centre"] < 1e-3


def test_objects_on_the_floor_release_almost_nothing():
    d = scene_dict([cup("floor_bottle", (2, 2), "floor", r=0.03, h=0.3),
                    cup("table_bottle", (0.57, 0), r=0.03, h=0.3)])
    r, *_ = run(d, ("earthquake", "wind"), {"earthquake.pga_g": 0.7})
    for f in ("earthquake", "wind"):
        assert r["floor_bottle"][f][0] == 0.0
        assert r["floor_bottle"][f][1] < 0.3 * r["table_bottle"][f][1]


def test_quake_tall_thin_bottle_beats_flat_book():
    d = scene_dict([cup("bottle", (0.5, 0.0), r=0.03, h=0.3),
                    box("book", [0.17, 0.24, 0.03], at=(0.45, 0.2))])
    for pga in (0.5, 0.7):
        r, *_ = run(d, ("earthquake",), {"earthquake.pga_g": pga})
        assert r["bottle"]["earthquake"][1] > 10 * r["book"]["earthquake"][1] + 1e-6
        assert r["bottle"]["earthquake"][0] > r["book"]["earthquake"][0]


def test_quake_strength_orders_risk():
    d = scene_dict([cup("bottle", (0.5, 0.0), r=0.03, h=0.3)])
    ps = [run(d, ("earthquake",), {"earthquake.pga_g": a})[0]["bottle"]["earthquake"][0]
          for a in (0.3, 0.5, 0.7, 1.0)]
    assert all(a < b for a, b in zip(ps, ps[1:], strict=False)), ps


def test_wind_leeward_edge_beats_windward_edge():
    d = scene_dict([cup("leeward", (0.55, 0), r=0.03, h=0.25), cup("windward", (-0.55, 0), r=0.03, h=0.25)])
    r, *_ = run(d, ("wind",), {"wind.direction_deg": 0})
    assert r["leeward"]["wind"][0] > 0.05 and r["windward"]["wind"][0] < 1e-3
    assert r["leeward"]["wind"][1] > r["windward"]["wind"][1]


def test_wind_sheltered_object_scores_lower_and_exposure_marches_upwind():
    objs = [cup("open", (0.3, 0.25), r=0.03, h=0.25), cup("sheltered", (0.3, -0.25), r=0.03, h=0.25),
            box("screen", [0.1, 0.3, 0.4], at=(0.15, -0.25))]
    r, spec, scene, cfg, params = run(scene_dict(objs), ("wind",), {"wind.direction_deg": 0})
    assert r["sheltered"]["wind"][1] < 0.2 * r["open"]["wind"][1]
    from fallrisk_jax.engine.physics import object_geometry

    geom = object_geometry(scene, params, cfg.physics.n_directions)
    ex = np.asarray(F.exposure(scene, geom, cfg))
    assert ex[0, 0] == pytest.approx(1.0) and ex[1, 0] < 0.4  # the screen is upwind (-x) of "sheltered"
    assert ex[1, 8] == pytest.approx(1.0)  # wind from the other side: nothing upwind


def test_direction_weights_and_gust_factors():
    w = F.direction_weights(16, None, 15.0)
    assert np.allclose(w, 1 / 16)
    w = F.direction_weights(16, 90.0, 15.0)
    assert w.sum() == pytest.approx(1.0) and w.argmax() == 4 and w[4] > 0.5
    g = F.gust_peak_factors(load_config())
    # the peak of the reference gusts over 3 s (the validator's own process): median ~1.49
    assert np.all(np.diff(g) > 0) and 1.35 < g.mean() < 1.65


def test_shelf_walls_keep_objects_in():
    shelf = {"name": "shelf", "type": "shelf", "pos": [0, 0], "size": [0.8, 0.3, 1.6],
             "boards": [0.05, 0.8, 1.6], "back": True}
    # the same board without walls: a 0.76 x 0.28 box top at the same height
    bare = {"name": "bare", "type": "box", "pos": [2, 0], "size": [0.76, 0.28, 0.8]}
    objs = [cup("side", (0.34, 0.0), "shelf/1", r=0.03, h=0.3),
            cup("front", (0.0, -0.1), "shelf/1", r=0.03, h=0.3),
            cup("bare_side", (0.34, 0.0), "bare", r=0.03, h=0.3)]
    r, *_ = run(scene_dict(objs, [shelf, bare]), ("earthquake",), {"earthquake.pga_g": 0.7})
    p = {k: v["earthquake"][0] for k, v in r.items()}
    # the side panel stops the fall that the bare edge allows; the open front lets it out
    assert p["bare_side"] > 1.2 * p["side"] and p["front"] > p["side"], p


@pytest.mark.parametrize("pga", [0.012, 0.5])
def test_quake_work_on_a_ball_closed_form(pga):
    """A ball's quake work toward each direction: the pulses' (peak: component_peak_share x pga) excess
    velocities over the rolling threshold
    c_rr g (by quadrature), summed as for a block, at mobility 5/7, 1/2 m k sum dv^2; but no more than rolling
    k x the Newmark block's displacement, NEWMARK_SHARE(r = c_rr / pga) x pga g tau^2, against c_rr m g. At
    0.012 g the sum is the smaller, at 0.5 g the cap; the tipping work meets a FAR barrier (p_topple 0)."""
    import math

    from scipy.integrate import quad

    r, spec, scene, cfg, params = run(scene_dict([ball("g", (0.3, 0.0), r=0.1)]), ("earthquake",),
                                      {"earthquake.pga_g": pga})
    from fallrisk_jax.engine.physics import object_geometry

    geom = object_geometry(scene, params, cfg.physics.n_directions, cfg.physics.rolling_resistance)
    load = F.earthquake(scene, geom, params, cfg)
    q, g = cfg.earthquake, cfg.physics.gravity
    m = 700 * 4 / 3 * math.pi * 0.1 ** 3
    k, c = 5 / 7, cfg.physics.rolling_resistance
    share = np.interp(np.log(np.clip(c / pga, F.NEWMARK_R[0], F.NEWMARK_R[-1])), np.log(F.NEWMARK_R),
                      F.NEWMARK_SHARE)
    cap = c * m * g * k * share * pga * g * q.pgd_per_pga_s2
    # pulses at pulse_freq_ratio x each ground frequency, peaking at the one-direction share of the pga
    f_g = q.freq_lo_hz + (q.freq_hi_hz - q.freq_lo_hz) * (np.arange(q.n_freq) + 0.5) / q.n_freq
    freqs = f_g * q.pulse_freq_ratio
    for i, f in enumerate(freqs):
        # n = 2 f T pulses (not an integer: the last counts by its fraction), the k-th largest at the
        # Rayleigh quantile 1 - (k - 1/2) / n, the largest scaled to the peak
        n = max(2 * f * q.strong_s, 1.0)
        kk = np.arange(1, int(np.ceil(n)) + 1)
        ray = np.sqrt(-2 * np.log(np.minimum((kk - 0.5) / n, 1.0)))
        count = np.clip(n - kk + 1, 0, 1)
        T = 0.5 / f
        dv = [quad(lambda t, a=a, T=T: max(a * math.sin(math.pi * t / T) - c * g, 0.0), 0, T, limit=200)[0]
              for a in q.component_peak_share * pga * g * ray / ray[0]]
        energy = 0.5 * m * k * float(np.sum(count * np.square(dv)))
        assert (energy < cap) == (pga < 0.1)
        assert float(load.w_slide[0, 0, i]) == pytest.approx(min(energy, cap), rel=2e-3)
    from fallrisk_jax.engine.pipeline import score_jit

    assert float(score_jit(scene, params, cfg, ("earthquake",))["earthquake"].p_topple[0]) < 1e-6


def test_a_ball_leaves_where_a_block_of_its_size_stays():
    """A 0.2 m ball and a 0.2 m cube, each 0.1 m from two of the table's edges: at 0.7 g the cube (friction
    0.6, tip threshold g d / h = 1 g) stays, the ball rolls off in a good share of quakes (the simulator,
    under the reference quake, rolls such a ball 0.1 m from one edge off in 0.43 of 0.7 g quakes and 0.18 of
    0.5 g ones: tests/test_sim.py); a 12 m/s wind rolls the ball (its drag beats c_rr m g) but cannot tip it,
    and the cube stays. On the floor the ball has no edge to leave."""
    objs = [ball("ball", (0.5, 0.3), r=0.1), box("cube", [0.2, 0.2, 0.2], at=(0.5, -0.3)),
            ball("floor_ball", (2.0, 2.0), "floor", r=0.1)]
    r, *_ = run(scene_dict(objs), ("earthquake", "wind"), {"earthquake.pga_g": 0.7})
    assert r["ball"]["earthquake"][0] > 0.2 and r["cube"]["earthquake"][0] < 0.01
    assert r["ball"]["wind"][0] > 0.5 and r["cube"]["wind"][0] < 0.01
    assert r["floor_ball"]["earthquake"][0] < 1e-3 and r["floor_ball"]["wind"][0] < 1e-3


def test_wind_work_on_a_ball_against_its_motion_under_the_reference_gusts():
    """A lone ball in a 12 m/s wind: drag 1/2 rho C_d (pi r^2) v^2 (its disc, not the (2r)^2 square of its
    box), rolling against c_rr m g at 5/7 of the excess acceleration. The engine's travel (the gust tables'
    Coulomb block, ``engine.wind``) against a direct integration of the ball under the validator's own gust
    process (``validate.quake.gust_factor``, 2 ms steps, 3 s, then coasting to rest at most 1.5 s):
    x'' = 5/7 (F(t) / m - c_rr g) while it rolls, quantiles of x over 300 paths at the engine's levels, worth
    c_rr m g x. No tipping work (all its weight is in the rolling mode).

    Before the gust tables the travel was 1/2 k (F_peak/m - c_rr g) T^2 over the whole 3 s at the peak gust,
    which slid any object barely past its friction limit metres."""
    import math

    from fallrisk_jax.validate.quake import DT, POST_S, gust_factor

    r, spec, scene, cfg, params = run(scene_dict([ball("g", (0.0, 0.0), r=0.05, mass=0.05)]), ("wind",))
    from fallrisk_jax.engine.physics import object_geometry

    geom = object_geometry(scene, params, cfg.physics.n_directions, cfg.physics.rolling_resistance)
    load = F.wind(scene, geom, params, cfg)
    w, g, c = cfg.wind, cfg.physics.gravity, cfg.physics.rolling_resistance
    S = w.n_speed
    f_mean = 0.5 * w.air_density * 0.47 * math.pi * 0.05 ** 2 * w.speed_ms ** 2
    rng = np.random.default_rng(7)
    G = np.stack([gust_factor(rng, int(round(w.duration_s / DT))) for _ in range(300)])
    k, dec = 5 / 7, c * g
    v = np.zeros(len(G))
    x = np.zeros(len(G))
    for i in range(G.shape[1]):
        a = k * (f_mean * G[:, i] ** 2 / 0.05 - dec)
        v = np.where((v > 0) | (a > 0), np.maximum(v + a * DT, 0.0), 0.0)
        x += v * DT
    t = np.minimum(v / (k * dec), POST_S)
    x = x + v * t - 0.5 * k * dec * t * t
    ref = c * 0.05 * g * np.quantile(x, (np.arange(S) + 0.5) / S)
    assert ref.min() > 0
    for d in (0, 5, 11):
        np.testing.assert_allclose(np.asarray(load.w_slide[0, d, :S]), ref, rtol=0.06)
        assert float(jnp.sum(load.weight[0, d, S:])) == 0.0  # a ball never tips
    assert float(jnp.max(jnp.abs(load.w_tip[0]))) == 0.0


def test_lying_roll_off_is_the_roll_tables_share_of_each_open_side():
    """``lying_roll_off`` x ``Release.roll_off`` = P(the rest of the quake rolls the toppled cylinder off):
    the two open rolling sides' (+-90 deg) shares of ROLL_SURVIVAL (interpolated here with numpy, linear in
    log y and in t0) at y = s / (2/3 pga g pgd), added; a wall on one side leaves the other's share alone,
    walls on both give 0. Farther edges and a later topple give less."""
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.physics import Geometry, release

    cfg = load_config(None, {"earthquake.pga_g": 0.5})
    params = init_params(cfg)
    D = cfg.physics.n_directions
    s = np.full((3, D), 0.4, np.float32)
    s[:, D // 4], s[:, 3 * D // 4] = 0.12, 0.25  # the sides of a cylinder toppled toward u_0
    wall = np.zeros((3, D), bool)
    wall[1, D // 4] = True
    wall[2, D // 4] = wall[2, 3 * D // 4] = True
    z = jnp.zeros(3)
    geom = Geometry(jnp.ones(3), jnp.full(3, 0.6), jnp.full(3, 0.15), jnp.full(3, 0.01), z + 0.9, z + 0.04,
                    jnp.full((3, D), 0.04), jnp.asarray(s), jnp.asarray(wall), jnp.zeros((3, D)),
                    jnp.full((3, D), 0.08), z + 0.3, jnp.full((3, D), 0.024), jnp.ones(3, bool),
                    jnp.zeros(3, bool), jnp.ones(3))
    p_roll = np.asarray(F.lying_roll_off(geom, params, cfg) * release(geom, 9.81, 0.01).roll_off)[:, 0]
    q = cfg.earthquake
    scale = 2.0 / 3.0 * 0.5 * 9.81 * q.pgd_per_pga_s2
    t0 = (1.0 - q.roll_after_share) * F.QUAKE_RECORD_S

    def surv(dist):
        rows = [np.interp(np.log(np.clip(dist / scale, F.ROLL_Y[0], F.ROLL_Y[-1])), np.log(F.ROLL_Y), r)
                for r in F.ROLL_SURVIVAL]
        return np.interp(t0, F.ROLL_T0, rows)

    np.testing.assert_allclose(p_roll, [surv(0.12) + surv(0.25), surv(0.25), 0.0], rtol=1e-4, atol=1e-6)
    assert 0.2 < p_roll[0] < 1.0
    assert surv(0.25) < surv(0.12)
    late = params._replace(log_roll_after_share=jnp.log(jnp.float32(0.4)))
    assert float(F.lying_roll_off(geom, late, cfg)[0, 0]) < float(F.lying_roll_off(geom, params, cfg)[0, 0])

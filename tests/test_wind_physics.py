"""The wind field's closed forms (``engine.wind``) against the reference wind: the gust tables against a fresh
Monte Carlo of the validator's gust process, tip-or-slide, the shelter rays, and MuJoCo toppling."""
import json
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.engine import wind as W
from fallrisk_jax.engine.physics import object_geometry

from .helpers import ball, box, cup, run, scene_dict

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _script(name: str):
    """A derivation script under scripts/ imported as a module (its reference functions, not its CLI)."""
    import importlib

    sys.path.insert(0, str(SCRIPTS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(SCRIPTS))


def _derive():
    return _script("derive_wind_tables")


def test_gust_tables_are_the_reference_process():
    """The stored tables (4000 paths) against 300 fresh paths of ``validate.quake.gust_factor`` (another
    seed): the peak's and a rocking block's (rate 7 /s) quartiles within 0.03 of the gust factor, and a
    Coulomb block's travel at c = 1.0 (its 0.2-0.6 quantiles) within 15 %; the rocking block's effective
    peak rises with its rate toward the raw peak, and the travel falls with the friction threshold c."""
    d = _derive()
    tab = json.loads(W.TABLES.read_text())
    lv = np.asarray(tab["levels"])
    G = d.gust_paths(300, seed=11)
    q = [0.25, 0.5, 0.75]
    np.testing.assert_allclose(np.interp(q, lv, tab["peak"]), np.quantile(G.max(1), q), atol=0.03)
    i7 = tab["tip_rate"].index(7.0)
    fresh = d.critical_gust(G, [7.0], iters=12)[0]
    np.testing.assert_allclose(np.interp(q, lv, tab["tip"][i7]), np.quantile(fresh, q), atol=0.03)
    tip = np.asarray(tab["tip"])
    assert np.all(np.diff(tip[:, len(lv) // 2]) > 0) and tip[-1, len(lv) // 2] < np.median(tab["peak"])
    ic = tab["slide_c"].index(1.0)
    travel = d.slide_travel(G, [1.0])[0]
    q = [0.2, 0.4, 0.6]  # its upper tail is long: 300 paths pin these within ~10 %
    np.testing.assert_allclose(np.interp(q, lv, tab["slide"][ic]), np.quantile(travel, q), rtol=0.15)
    slide = np.asarray(tab["slide"])
    assert np.all(np.diff(slide[:, len(lv) // 2]) <= 0)


def test_the_rocking_block_goes_over_at_the_static_threshold():
    """The tables' linearised rocking block under a steady force: it goes over exactly when the force beats
    the tipping threshold (c < G = 1 after the ramp), whatever its rate; and a gust that beats the threshold
    for an instant too short to lift it over does not tip a slow block."""
    d = _derive()
    steady = np.minimum(np.arange(1500) * 0.002 / 0.3, 1.0)[None]
    over = d.tips(steady ** 2, np.array([[0.99, 1.01]] * 3), np.array([[3.0], [7.0], [30.0]]))
    assert over[:, 0].all() and not over[:, 1].any()
    spike = np.full((1, 1500), 0.9)
    spike[0, 700:705] = 1.3  # 10 ms at 1.3 x the threshold's gust
    over = d.tips(spike ** 2, np.array([[1.0, 1.0]]).T, np.array([[3.0], [60.0]]))
    assert not over[0, 0]


def test_slender_objects_tip_and_squat_ones_slide():
    """A force at the centre of mass tips a block (d / h < mu) or slides it (d / h > mu), never both: the Load
    holds each gust sample once in the sliding mode (no tipping work) and once in the tipping mode (no sliding
    work), weighted by a soft indicator of d / h >= mu."""
    objs = [box("book", [0.03, 0.18, 0.24], at=(0.0, 0.2)), box("cube", [0.075, 0.075, 0.07], at=(0.0, -0.2))]
    r, spec, scene, cfg, params = run(scene_dict(objs), ("wind",))
    geom = object_geometry(scene, params, cfg.physics.n_directions)
    weight, w_slide, w_tip = W.wind_load(scene, geom, params, cfg)
    S = cfg.wind.n_speed
    slide_share = np.asarray(jnp.sum(weight[..., :S], -1) / jnp.sum(weight, -1))
    # broadside (along x, d / h = 0.125) the book tips; edge-on (along y, d / h = 0.75 > 0.6) it slides
    assert slide_share[0, 0] < 0.01 and slide_share[0, 8] < 0.01 and slide_share[0, 4] > 0.6
    assert slide_share[1].min() > 0.7
    assert np.allclose(np.asarray(w_slide[..., S:]), 0.0) and np.allclose(np.asarray(w_tip[..., :S]), 0.0)


def test_shelter_rays_follow_the_reference_pattern():
    """Wind toward +x: a screen 0.3 m upwind, as tall as the object, blocks all five rays; from the other side
    nothing is upwind; a screen 1.0 m upwind (beyond the 1 m reach of the rays from the centre) blocks none.
    A flat book on a shelf board beside the side panel, the wind blowing from the panel: the panel shelters
    it, though its rays run only 0.6 of its half-height above the board (cast against the solids, they pass
    over the board and meet the panel)."""
    base = [cup("can", (0.3, 0.0), r=0.04, h=0.25)]
    screen = box("screen", [0.02, 0.4, 0.3], at=(0.0, 0.0))

    def expo(objs, furn=None):
        r, spec, scene, cfg, params = run(scene_dict(objs, furn), ("wind",))
        geom = object_geometry(scene, params, cfg.physics.n_directions)
        return np.asarray(W.exposure(scene, geom, cfg))

    assert expo(base)[0, 0] == pytest.approx(1.0)
    assert expo(base + [screen])[0, 0] == pytest.approx(0.0)
    assert expo(base + [screen])[0, 8] == pytest.approx(1.0)
    big = [{"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [3.0, 0.8], "height": 0.75}]
    far = box("far", [0.02, 0.4, 0.3], at=(-0.8, 0.0))  # its face 1.09 m from the can's centre
    assert expo(base + [far], big)[0, 0] == pytest.approx(1.0)
    shelf = [{"name": "shelf", "type": "shelf", "pos": [0, 0], "size": [0.8, 0.3, 1.6],
              "boards": [0.05, 0.8, 1.6], "back": True}]
    flat = box("flat", [0.15, 0.2, 0.03], at=(0.25, 0.0), support="shelf/1")
    assert expo([flat], shelf)[0, 8] == pytest.approx(0.0)  # toward -x: the +x panel is upwind


@pytest.mark.slow
def test_a_bottle_topples_in_mujoco_as_often_as_the_engine_says():
    """A bottle alone in the middle of a large table (no edge within reach, nothing upwind) under the
    reference wind at 10 and 12 m/s: the validator's topple rate over 60 trials against the engine's
    P(topple) (the rocking block at the gust tables' effective peak): within the Wilson 95 % interval widened
    by 0.05. At 10 m/s the bottle (static threshold 13 m/s) topples in about half the trials: only the gusts'
    peaks, followed by its rocking, tip it."""
    pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")
    from fallrisk_jax.scene.spec import parse_scene
    from fallrisk_jax.validate.sim import simulate, wilson

    big = {"name": "big", "type": "box", "pos": [0.0, 0.0], "size": [3.0, 3.0, 0.75]}
    d = scene_dict([cup("bottle", (0.0, 0.0), "big", r=0.0385, h=0.29, mass=0.78)], [big])
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import from_physical, init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    cfg = load_config(None)
    spec = parse_scene(d)
    for speed in (10.0, 12.0):
        params = from_physical({"wind_speed_ms": speed}, init_params(cfg))
        out = score_jit(build_scene(spec, cfg), params, cfg, ("wind",))["wind"]
        engine = float(out.p_topple[0] + out.p_fall[0])
        sim = simulate(spec, f"wind_{speed:g}", trials=60, seed=3, workers=1, progress=False)["bottle"]
        p_sim = sim[0] + sim[3]
        lo, hi = wilson(round(p_sim * 60), 60)
        assert lo - 0.05 <= engine <= hi + 0.05, (speed, engine, p_sim)



def test_a_toppled_bottle_carries_over_an_edge_within_its_centre_of_percussion():
    """A bottle toppled by the reference wind (toward +x, no jitter) toward a board's edge: lying down with
    the edge under it, it goes on over the edge when that lies within its centre of percussion about the
    pivot, ``d + rho_O^2 / h`` (0.243 m here), not only when its centre lands beyond it (``d + h`` = 0.184
    m). MuJoCo (8 trials, two boards 1.5 m apart): the edge 0.215 m ahead, it falls off in nearly every trial
    that topples it; 0.275 m ahead, it stays on the board. The engine's ``off_after_tip`` toward +x: > 0.9
    and < 0.1."""
    pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")
    import jax

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.physics import release
    from fallrisk_jax.scene.device import Scene, host_scene
    from fallrisk_jax.scene.spec import parse_scene
    from fallrisk_jax.validate.sim import SceneSim, parse_field

    r, H = 0.0305, 0.307
    h = H / 2
    rho2 = (3 * r * r + H * H) / 12 + r * r + h * h
    edges = (0.215, 0.275)
    boards = [{"name": f"b{i}", "type": "box", "pos": [s - 0.5, 1.5 * i], "size": [1.0, 1.0, 1.0]}
              for i, s in enumerate(edges)]
    spec = parse_scene(scene_dict([cup(f"bottle{i}", (0.5 - s, 0.0), f"b{i}", r=r, h=H)
                                   for i, s in enumerate(edges)], boards))
    cfg = load_config(None)
    host = host_scene(spec, cfg)  # the geometry needs no occupancy grid
    geom = jax.jit(object_geometry, static_argnums=2)(Scene(host.objects, host.surfaces, None),
                                                      init_params(cfg), cfg.physics.n_directions)
    np.testing.assert_allclose(np.asarray(geom.tip_over)[:2, 0], r + rho2 / h, atol=1e-4)
    off = np.asarray(release(geom, 9.81, cfg.risk.length_softness_m).off_after_tip)[:2, 0]
    assert off[0] > 0.9 and off[1] < 0.1, off
    sim = SceneSim(spec, parse_field("wind_12", direction_deg=0.0, jitter_deg=0.0))
    out = np.array([sim.trial([11, k]) for k in range(8)])  # [trial, fell / toppled, object]
    fell, toppled = out[:, 0].sum(0), out[:, 1].sum(0)
    assert np.all(fell + toppled >= 6), (fell, toppled)  # the wind topples it nearly always
    assert fell[0] >= toppled[0] + 4 and fell[1] <= 1, (fell, toppled)


def test_shelter_rays_are_mujocos_rays():
    """The engine's five shelter rays per object and direction, cast against the scene's solids, against the
    validator's own (``mj_ray`` at the settled pose, ``SceneSim.drag_coefficients``): the same exposure in
    every one of the 16 directions for bottles, a turned box, a mug and a ball on a table beside a shelf,
    some a few centimetres beside another's rays (which the grid's painting, dilated by up to a voxel,
    had blocked)."""
    pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")
    import jax

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.physics import directions
    from fallrisk_jax.scene.device import Scene, host_scene
    from fallrisk_jax.scene.spec import parse_scene
    from fallrisk_jax.validate.sim import SceneSim, parse_field

    furn = [{"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [1.2, 0.8], "height": 0.75},
            {"name": "shelf", "type": "shelf", "pos": [0.0, 0.75], "size": [0.8, 0.3, 1.2],
             "boards": [0.05, 0.6, 1.2], "back": True}]
    objs = [cup("b1", (0.1, 0.05), r=0.035, h=0.28), cup("b2", (-0.25, 0.11), r=0.03, h=0.25),
            box("crate", [0.2, 0.12, 0.15], at=(0.3, -0.2), yaw_deg=30.0), cup("mug", (-0.1, -0.25)),
            ball("ball", (0.45, 0.2), r=0.05),
            box("book", [0.03, 0.2, 0.25], at=(0.13, 0.0), support="shelf/1")]
    spec = parse_scene(scene_dict(objs, furn))
    cfg = load_config(None)
    D = cfg.physics.n_directions
    host = host_scene(spec, cfg)
    scene = Scene(host.objects, host.surfaces, None, host.solids)  # the rays need no occupancy grid
    ours = np.asarray(jax.jit(lambda sc, pr: W.exposure(sc, object_geometry(sc, pr, D), cfg))(
        scene, init_params(cfg)))
    sim = SceneSim(spec, parse_field("wind_12"))
    p = sim.field.params
    u = np.asarray(directions(D))
    for d in range(D):
        dv = np.array([u[d, 0], u[d, 1], 0.0])
        coef = sim.drag_coefficients(dv)
        reach, p["ray_reach"] = p["ray_reach"], -1.0  # every ray clear: the bare drag
        bare = sim.drag_coefficients(dv)
        p["ray_reach"] = reach
        np.testing.assert_allclose(ours[:, d], coef / bare, atol=1e-6, err_msg=f"direction {d}")
    assert 0.0 < ours.mean() < 1.0 and np.any((ours > 0) & (ours < 1))  # some rays blocked, some not


def test_an_object_scored_alone_keeps_its_shelter():
    """``sensitivity.alone`` (the advice scores a moved object by itself): its shelter rays meet the others'
    solids as in the whole room, never its own (which would block every ray from inside it)."""
    import jax

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.fitting.sensitivity import alone
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene

    objs = [cup("a", (0.0, 0.0), r=0.04, h=0.25), cup("b", (-0.3, 0.02), r=0.05, h=0.3),
            box("c", [0.1, 0.1, 0.2], at=(0.3, 0.0))]
    cfg = load_config(None)
    scene = build_scene(parse_scene(scene_dict(objs)), cfg)
    D = cfg.physics.n_directions
    expo = jax.jit(lambda sc: W.exposure(sc, object_geometry(sc, init_params(cfg), D), cfg))
    whole = np.asarray(expo(scene))
    assert whole[0, 0] < 1.0 and whole[0, D // 2] < 1.0  # b shelters a from -x, c from +x
    for k in range(3):
        np.testing.assert_allclose(np.asarray(expo(alone(scene, k)))[0], whole[k], atol=1e-6)


def _derive_roll():
    return _script("derive_wind_roll")


def test_a_lying_cylinder_rolls_off_its_open_sides_by_the_roll_table():
    """``wind.lying_roll_off`` against its closed form on a square support of half-side 0.3 m (16
    directions; its ``s_exit`` points lie on the square, corners included, so the outline is the square).
    Toppled toward ``u_0`` (+x) a cylinder lies ``d + h`` = 0.2 m ahead and rolls along +-y: both edges 0.3 m
    away wherever it stood along x, so ``2 S(0.3)`` over the two open sides, even for one standing 0.05 m
    from the edge behind it (it rolls from where it lies); the +y edge a wall: ``S(0.3)``
    over one open side; the floor (no edges): 0. The table is a per-sense survival: 1/2 at 0, falling, and
    above 0 (no hard cut) even 1.5 m away."""
    from types import SimpleNamespace

    D, a = 16, 0.3
    ang = 2 * np.pi * np.arange(D) / D
    u = np.stack([np.cos(ang), np.sin(ang)], -1)

    def exits(cx):  # distance from (cx, 0) inside the square |x|, |y| <= a to its outline along each u_k
        with np.errstate(divide="ignore"):
            tx = np.where(u[:, 0] > 0, (a - cx) / u[:, 0], np.where(u[:, 0] < 0, (-a - cx) / u[:, 0], np.inf))
            ty = np.where(u[:, 1] != 0, a / np.abs(u[:, 1]), np.inf)
        return np.minimum(tx, ty)

    s = np.stack([exits(0.0), exits(-0.25), exits(0.0), np.full(D, 1e9)]).astype(np.float32)
    wall = np.zeros((4, D), bool)
    wall[2, 3:6] = True  # object 2: the +y side (directions 3-5) is a wall
    import jax

    roll = jax.jit(lambda s, w, d, h: W.lying_roll_off(SimpleNamespace(s_exit=s, wall=w, d_tip=d, h=h)))
    ag = np.asarray(roll(jnp.asarray(s), jnp.asarray(wall), jnp.full((4, D), 0.03, jnp.float32),
                         jnp.full((4,), 0.17, jnp.float32)))
    S = float(W.roll_survival(jnp.asarray(a, jnp.float32)))
    assert ag[0, 0] == pytest.approx(2 * S, rel=1e-4)
    assert ag[1, 0] == pytest.approx(2 * S, rel=1e-4)  # stood 0.05 m from the -x edge
    assert ag[2, 0] == pytest.approx(2 * S, rel=1e-4)  # S(0.3) over Release.roll_off's 1/2
    assert ag[3, 0] == 0.0
    sv = np.asarray(W.roll_survival(jnp.linspace(0.0, 1.5, 31)))
    assert sv[0] == pytest.approx(0.5) and np.all(np.diff(sv) <= 0) and sv[-1] > 0.0


@pytest.mark.slow
def test_the_roll_table_is_the_validators_lying_cylinders():
    """The stored roll table (``data/wind_roll.json``) against a fresh run of its own experiment on the
    validator (another seed, 4 cylinders, 10 trials): of the cylinders the reference wind toppled, the share
    that drifted more than 0.04 m across the wind, and more than 0.1 m, within the Wilson 99 % interval of the
    fresh count of the table's ``2 S(y)``."""
    pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")
    from fallrisk_jax.fitting.metrics import wilson

    d = _derive_roll()
    e = np.abs(d.excursions(2, 10, seed=7, workers=1))
    assert len(e) >= 12, len(e)  # the cylinders topple in most trials
    for y in (0.04, 0.1):
        lo, hi = wilson(int(np.sum(e > y)), len(e), z=2.576)
        assert lo <= 2 * float(W.roll_survival(jnp.asarray(y))) <= hi, (y, np.mean(e > y), len(e))


@pytest.mark.slow
def test_a_bottle_toppled_along_an_edge_rolls_off_it_as_often_as_the_engine_says():
    """Two bottles on two large boards, the reference wind toward +x (+-15 deg, the reference's given
    direction) toppling them along a board edge that runs 0.045 m and 0.25 m beside them (+y; every other
    edge far): lying on its side each drifts across the wind and rolls off that edge (a fall) as ``P(topple)
    x S(s)`` says (``wind.lying_roll_off``). MuJoCo, 16 trials: the near bottle's falls within the Wilson 95 %
    interval (widened by 0.05) of the engine's p_fall, the far one's at most one; the engine gives the far one
    under 0.02 and, before the wind had any agitation, gave both 0. (Without the jitter, a heading along the
    bottle's own axes, MuJoCo's toppled bottle stays on its line: the drift is the reference's, at headings
    that do not line up with the body.)"""
    pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.fitting.metrics import wilson
    from fallrisk_jax.scene.device import build_scene
    from fallrisk_jax.scene.spec import parse_scene
    from fallrisk_jax.validate.sim import SceneSim, parse_field

    r, H, gaps = 0.0305, 0.307, (0.045, 0.25)
    boards = [{"name": f"b{i}", "type": "box", "pos": [0.0, 2.0 * i], "size": [1.5, 1.5, 1.0]}
              for i in range(len(gaps))]
    spec = parse_scene(scene_dict([cup(f"bottle{i}", (0.0, 0.75 - g), f"b{i}", r=r, h=H)
                                   for i, g in enumerate(gaps)], boards))
    cfg = load_config(None, {"wind.direction_deg": 0.0})
    out = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, ("wind",))["wind"]
    engine = np.asarray(out.p_fall)[:2]
    assert engine[1] < 0.02 and engine[0] > 0.1, engine
    sim = SceneSim(spec, parse_field("wind_12", direction_deg=0.0))
    res = np.array([sim.trial([13, k]) for k in range(16)])  # [trial, fell / toppled, object]
    fell = res[:, 0].sum(0)
    lo, hi = wilson(int(fell[0]), 16)
    assert lo - 0.05 <= engine[0] <= hi + 0.05, (fell, engine)
    assert fell[1] <= 1, (fell, engine)

"""The jitted pipeline: jit == no-jit, vmap == loop, invariances, gradients vs finite differences."""
import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import Params, init_params
from fallrisk_jax.engine.pipeline import score, score_batch, score_jit, stack_scenes, total_risk
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import parse_scene

from .helpers import SHAPES, ball, box, cup, scene_dict

SHELF = {"name": "shelf", "type": "shelf", "pos": [1.2, 0.9], "yaw_deg": 30, "size": [0.8, 0.3, 1.6],
         "boards": [0.05, 0.8, 1.6], "back": True}
TABLE = {"name": "table", "type": "table", "pos": [0.0, 0.0], "yaw_deg": 10, "size": [1.2, 0.8],
         "height": 0.75}
OBJS = [cup("bottle", (0.5, 0.1), r=0.03, h=0.3),
        box("cereal", [0.07, 0.19, 0.28], at=(-0.5, 0.3), yaw_deg=20),
        cup("vase", (0.1, -0.1), "shelf/2", r=0.05, h=0.35), box("book", [0.17, 0.24, 0.03], at=(0.0, 0.0)),
        cup("mug", (0.0, 0.0), "book", h=0.09), cup("floor_bottle", (-1.0, -1.0), "floor", r=0.04, h=0.3)]
SETS = {"earthquake.pga_g": 0.6}


def _scene(d, cfg):
    return build_scene(parse_scene(d), cfg)


def _as_np(res):
    return {f: {k: np.asarray(getattr(r, k)) for k in r._fields} for f, r in res.items()}


def _close(a, b, rtol=1e-4, atol=1e-6):
    for f in a:
        for k in a[f]:
            np.testing.assert_allclose(a[f][k], b[f][k], rtol=rtol, atol=atol, err_msg=f"{f}.{k}")


def test_jit_equals_no_jit():
    # padded to helpers.SHAPES under the default static config, as tests/test_properties.py's jit == no-jit
    # property (the same xdist unit, conftest.GROUPS): the ~600 single-op programs of the op-by-op run, and
    # the jitted one, are compiled once for both tests (the padding rows are compared too). The quake
    # strength is a Params leaf (init_params of a config with it; the fields read params.pga_g)
    cfg = load_config(None)
    d = scene_dict(OBJS[:2] + OBJS[3:5], [TABLE])
    scene = build_scene(parse_scene(d), cfg, SHAPES)
    p = init_params(load_config(None, SETS))
    np.testing.assert_allclose(float(p.pga_g), SETS["earthquake.pga_g"], rtol=1e-6)
    a = _as_np(score_jit(scene, p, cfg, ("earthquake", "wind")))
    with jax.disable_jit():
        b = _as_np(score(scene, p, cfg, ("earthquake", "wind")))
    _close(a, b)
    assert a["earthquake"]["p_fall"].dtype == np.float32


def test_vmap_equals_a_loop():
    cfg = load_config(None, SETS)
    ds = [scene_dict(OBJS, [TABLE, SHELF]), scene_dict(OBJS[:2], [TABLE]),
          scene_dict([cup("c", (0.55, 0.35))], [TABLE])]
    specs = [parse_scene(d) for d in ds]
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = [build_scene(s, cfg, shapes) for s in specs]
    p = init_params(cfg)
    batch = _as_np(score_batch(stack_scenes(scenes), p, cfg, ("earthquake", "wind")))
    for i, sc in enumerate(scenes):
        one = _as_np(score_jit(sc, p, cfg, ("earthquake", "wind")))
        _close({f: {k: v[i] for k, v in batch[f].items()} for f in batch}, one)
        # padding does not change the answer
        own = _as_np(score_jit(build_scene(specs[i], cfg), p, cfg, ("earthquake", "wind")))
        n = len(specs[i].objects)
        _close({f: {k: v[:n] for k, v in one[f].items()} for f in one},
               {f: {k: v[:n] for k, v in own[f].items()} for f in own})


def _transform(d, dx, dy, turn_deg):
    d = copy.deepcopy(d)
    t = math.radians(turn_deg)
    c, s = math.cos(t), math.sin(t)
    for f in d["furniture"]:
        x, y = f["pos"]
        f["pos"] = [c * x - s * y + dx, s * x + c * y + dy]
        f["yaw_deg"] = f.get("yaw_deg", 0) + turn_deg
    for o in d["objects"]:
        if o["support"] == "floor":
            x, y = o["at"]
            o["at"] = [c * x - s * y + dx, s * x + c * y + dy]
            o["yaw_deg"] = o.get("yaw_deg", 0) + turn_deg
    return d


@pytest.mark.parametrize("dx,dy,turn", [(0.37, -1.21, 0), (0.0, 0.0, 90), (-0.8, 0.45, 90)])
def test_translating_or_turning_the_scene_leaves_risk_unchanged(dx, dy, turn):
    cfg = load_config(None, SETS)
    d = scene_dict(OBJS, [TABLE, SHELF])
    p = init_params(cfg)
    a = _as_np(score_jit(_scene(d, cfg), p, cfg, ("earthquake", "wind")))
    b = _as_np(score_jit(_scene(_transform(d, dx, dy, turn), cfg), p, cfg, ("earthquake", "wind")))
    # earthquake: exact; wind: the exposure rays march a re-voxelised grid (5 cm), so a ray grazing a thin
    # bottle 1 m upwind may flip with the voxel phase; that moves one object's wind p_fall by < 10 %
    _close({"earthquake": a["earthquake"]}, {"earthquake": b["earthquake"]}, rtol=1e-4, atol=1e-6)
    _close({"wind": a["wind"]}, {"wind": b["wind"]}, rtol=0.1, atol=2e-3)
    assert a["earthquake"]["p_fall"].max() > 0.01 and a["wind"]["p_fall"].max() > 0.01


# The float64 gradient checks below (a scene of three objects; a ball by a table corner at two quake
# strengths) run one jitted program: both totals of a scene under one static config (earthquake.pga_g only
# starts Params; the fields read params.pga_g, so each case's strength is its Params leaf, init_params of a
# config with it), and both scenes padded to one shape (GRAD_SHAPES; padding rows score nothing).
# check_grads calls it a few times (eager float64 dispatch would compile every op on its own); the grads of
# either total and every case's evaluations share its forward and linearised compiles.
GRAD_CFG = load_config(None)
GRAD_SCENE = scene_dict(OBJS[:3], [TABLE, SHELF])
BALL_SCENE = scene_dict([ball("g", (0.45, 0.25), r=0.08)])
GRAD_SHAPES = common_shapes([needed_shapes(parse_scene(d), GRAD_CFG) for d in (GRAD_SCENE, BALL_SCENE)])


@jax.jit
def _both_totals(prm, scene):
    return jnp.stack([total_risk(prm, scene, GRAD_CFG, ("earthquake", "wind"), key)
                      for key in ("risk_J", "p_fall")])


def test_gradients_match_finite_differences_float64():
    with jax.enable_x64(True):
        scene = build_scene(parse_scene(GRAD_SCENE), GRAD_CFG, GRAD_SHAPES, dtype=jnp.float64)
        p = init_params(load_config(None, SETS), dtype=jnp.float64)
        np.testing.assert_allclose(float(p.pga_g), SETS["earthquake.pga_g"], rtol=1e-12)
        for i in range(2):
            f = lambda prm, i=i: _both_totals(prm, scene)[i]  # noqa: E731
            g = jax.grad(f)(p)
            leaves = jax.tree_util.tree_leaves(g)
            assert all(np.isfinite(float(x)) for x in leaves)
            # the physics leaves really move the risk
            for name in ("log_mass_scale", "log_friction_scale", "log_tau", "log_pga_g", "log_wind_speed"):
                assert abs(float(getattr(g, name))) > 0, name
            check_grads(f, (p,), order=1, modes=("rev",), eps=1e-5, atol=1e-6, rtol=1e-3)


@pytest.mark.parametrize("pga", [0.012, 0.3])
def test_a_balls_risk_has_finite_differences_gradients(pga):
    """A ball near a table corner under both quake branches (the pulse sum at 0.012 g, the Newmark cap at
    0.3 g) and wind: gradients equal finite differences (float64) and the quake strength moves the risk.
    The strength is a Params leaf (init_params of a config with that pga_g), so both cases (and the test
    above) run one program."""
    with jax.enable_x64(True):
        cfg = load_config(None, {"earthquake.pga_g": pga})
        scene = build_scene(parse_scene(BALL_SCENE), GRAD_CFG, GRAD_SHAPES, dtype=jnp.float64)
        p = init_params(cfg, dtype=jnp.float64)
        np.testing.assert_allclose(float(p.pga_g), pga, rtol=1e-12)

        def f(prm):
            return _both_totals(prm, scene)[0]  # risk_J
        g = jax.grad(f)(p)
        assert all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))
        for name in ("log_mass_scale", "log_pga_g", "log_wind_speed"):
            assert abs(float(getattr(g, name))) > 0, name
        check_grads(f, (p,), order=1, modes=("rev",), eps=1e-5, atol=1e-6, rtol=1e-3)


def test_params_round_trip_and_bounds():
    from fallrisk_jax.engine.params import from_physical, to_physical
    from fallrisk_jax.errors import InputError

    cfg = load_config()
    p = init_params(cfg)
    phys = to_physical(p)
    assert phys["pga_g"] == pytest.approx(0.3, rel=1e-5)
    assert phys["wind_speed_ms"] == pytest.approx(12, rel=1e-5)
    q = from_physical(phys)
    assert all(np.allclose(a, b, rtol=1e-5) for a, b in zip(p, q, strict=True))
    with pytest.raises(InputError, match="unknown parameter"):
        from_physical({"gravity": 3.0}, base=p)
    with pytest.raises(InputError, match="outside its bounds"):
        from_physical({"friction_scale": 100.0}, base=p)
    assert isinstance(p, Params)


def test_the_reports_masses_and_field_strengths_are_the_engines():
    """risk.json's mass_kg is physics.object_mass (density x volume or the given mass, times mass_scale), and
    its config block's quake and wind strengths are the params block's (to_physical), not recomputed."""
    from fallrisk_jax.engine.params import from_physical
    from fallrisk_jax.engine.physics import object_mass
    from fallrisk_jax.report.risk_json import build_report

    cfg = load_config()
    d = scene_dict([cup("cup", (0.2, 0.0), r=0.04, h=0.1),
                    box("heavy", [0.1, 0.2, 0.3], at=(-0.3, 0.1), mass=2.5),
                    ball("ball", (0.0, 0.25), r=0.05, density=300.0)], defaults={"density": 900.0})
    spec = parse_scene(d)
    scene = build_scene(spec, cfg, SHAPES)  # test_properties' padded shape: its compiled score_jit program
    params = from_physical({"mass_scale": 1.7, "pga_g": 0.45, "wind_speed_ms": 9.0}, base=init_params(cfg))
    res = score_jit(scene, params, cfg, ("earthquake", "wind"))
    rep = build_report(spec, res, params, cfg)
    want = 1.7 * np.array([900.0 * math.pi * 0.04 ** 2 * 0.1, 2.5, 300.0 * 4 / 3 * math.pi * 0.05 ** 3])
    got = np.array([o["mass_kg"] for o in rep["objects"]])
    np.testing.assert_allclose(got, np.round(want, 4), atol=1e-4)
    engine = np.asarray(object_mass(scene.objects, params))[:3]
    np.testing.assert_allclose(got, np.round(engine, 4), atol=1e-12)
    assert rep["config"]["earthquake"]["pga_g"] == rep["params"]["pga_g"] == pytest.approx(0.45, rel=1e-6)
    assert rep["config"]["wind"]["speed_ms"] == rep["params"]["wind_speed_ms"] == pytest.approx(9.0, rel=1e-6)

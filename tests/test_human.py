"""Human disturbance field (issue 3 items 4-6): reach, heights, rate semantics, gradients, input errors and
agreement with the simulated passers-by of the dev oracle."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.physics import object_geometry
from fallrisk_jax.engine.pipeline import score_jit
from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting.metrics import auc, spearman
from fallrisk_jax.human import field as human
from fallrisk_jax.human.body import DEFAULT as BODY
from fallrisk_jax.scene.device import Shapes, build_scene
from fallrisk_jax.scene.spec import load_scene_json, parse_scene

from .conftest import DATA

# one padded shape for the float32 tests: the dev oracle scenes' common padding, so every forward test and the
# oracle test share one compile of the human field
SHAPES = Shapes(K=13, Ns=14, P=4, Q=40, grid=(168, 160, 64))
CFG = load_config(None)
PARAMS = init_params(CFG)

TABLE = {"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [1.6, 1.0], "height": 0.75}
SHELF = {"name": "shelf", "type": "shelf", "pos": [0.0, 1.8], "size": [0.9, 0.35, 1.6],
         "boards": [0.05, 0.8, 1.4], "back": True}


def _cup(name, at, support="table", **kw):
    return {"name": name, "shape": "cylinder", "radius": 0.04, "height": 0.10, "support": support, "at": at,
            **kw}


ROOM = {"name": "room", "room": {"size": [5.0, 5.0]}, "furniture": [TABLE, SHELF],
        "objects": [_cup("corner", [0.75, -0.45]), _cup("centre", [0.0, 0.0]),
                    _cup("under", [0.2, 0.1], support="floor", height=0.3),
                    _cup("high", [0.0, 0.0], support="shelf/2"),
                    _cup("mid_shelf", [0.0, -0.05], support="shelf/1")]}


GRAD_SCRIPT = r"""
import jax, jax.numpy as jnp, numpy as np
from fallrisk_jax.human import field as human  # noqa: F401
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.pipeline import score
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene
cup = lambda n, at: {"name": n, "shape": "cylinder", "radius": 0.04, "height": 0.1, "support": "table",
                     "at": at}
d = {"name": "g", "room": {"size": [2.6, 2.2]},
     "furniture": [{"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [0.8, 0.6], "height": 0.75}],
     "objects": [cup("cup", [0.33, -0.24]),
                 {"name": "brick", "shape": "box", "size": [0.12, 0.12, 0.25], "support": "table",
                  "at": [-0.3, 0.22], "density": 2500}]}
with jax.enable_x64(True):
    cfg = load_config(None, {"human.path_tol": "1e-9", "human.path_lin_rtol": "1e-10",
                             "human.n_sources": "16"})
    scene = build_scene(parse_scene(d), cfg, dtype=jnp.float64)
    p0 = init_params(cfg, jnp.float64)

    def f(x, scene):
        p = p0._replace(log_path_temperature=x[0], log_motion_scale=x[1])
        return jnp.sum(score(scene, p, cfg, ("human",))["human"].p_fall)

    vg = jax.jit(jax.value_and_grad(f))
    x0 = jnp.array([p0.log_path_temperature, p0.log_motion_scale - 0.5])
    v, g = vg(x0, scene)
    eps = 1e-4
    fd = [float((vg(x0 + e, scene)[0] - vg(x0 - e, scene)[0]) / (2 * eps)) for e in jnp.eye(2) * eps]
    print("RESULT", float(v), float(g[0]), float(g[1]), fd[0], fd[1])
"""


def test_gradients_match_finite_differences():
    """d p_fall / d log T and d / d log motion_scale (float64) against central differences.

    Run in a fresh process: jax.enable_x64 toggled inside a process that already traced paths.primary_field
    in float32 fails with an int32/int64 index mix in paths._field_from_flows."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", GRAD_SCRIPT], cwd=root, capture_output=True, text=True,
                       timeout=600, env={**__import__("os").environ, "PYTHONPATH": str(root)})
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")]
    assert line, r.stderr[-3000:]
    v, g0, g1, fd0, fd1 = map(float, line[0].split()[1:])
    assert v > 0 and np.all(np.isfinite([g0, g1]))
    for g, fd in ((g0, fd0), (g1, fd1)):
        assert abs(g) > 1e-4, (g0, g1)
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9)


@pytest.fixture(scope="module")
def room():
    spec = parse_scene(ROOM)
    scene = build_scene(spec, CFG, SHAPES)
    out = score_jit(scene, PARAMS, CFG, ("human",))["human"]
    geom = object_geometry(scene, PARAMS, CFG.physics.n_directions)
    load = jax.jit(human.human_field, static_argnames=("cfg",))(scene, geom, PARAMS, CFG)
    names = [o.name for o in spec.objects]
    return spec, scene, out, load, names


def test_corner_beats_centre_and_unreachable_is_zero(room):
    spec, scene, out, load, names = room
    p = dict(zip(names, np.asarray(out.p_fall), strict=False))
    hit = dict(zip(names, np.asarray(load.weight).sum(axis=(1, 2)), strict=False))
    # a cup at a table corner next to the walkway is hit and can fall; 0.5 m in from every edge it cannot be
    # hit
    assert p["corner"] > 1e-3, p
    assert hit["centre"] == 0.0 and p["centre"] < 1e-9, (hit, p)
    # under the table: hands pass above the table top, feet cannot reach under it
    assert hit["under"] < 1e-9, hit
    # a board at 1.4 m is above every hand; the 0.8 m board, 0.13 m behind the shelf's open front, is in reach
    assert hit["high"] == 0.0, hit
    assert hit["mid_shelf"] > 1e-3, hit


def test_reach_matches_walkable_distance(room):
    """Zero exactly where no walkable cell lies within the limb's reach (independent numpy distance check)."""
    spec, scene, out, load, names = room
    wg = jax.jit(human.walkable_grid, static_argnames=("cfg",))(scene, CFG)
    walk = np.asarray(wg.walk)
    cell = wg.cell
    ij = np.argwhere(walk)
    cxy = np.asarray(wg.origin)[None] + (ij + 0.5) * cell
    hit = np.asarray(load.weight).sum(axis=(1, 2))
    h = CFG.human
    reach = max(float(BODY.hand.lateral_offset) + h.hand_reach_m + h.hand_radius_m,
                float(BODY.foot.lateral_offset) + h.foot_reach_m + h.foot_radius_m)
    for i, o in enumerate(spec.objects):
        dist = np.min(np.hypot(*(cxy - np.asarray(o.com[:2])).T))
        r_obj = 0.04  # every test object is a 4 cm cylinder
        # beyond reach + object radius + the kernels' half-cell ramp + one (diagonal) step: nothing
        if dist > reach + r_obj + 0.5 * cell + np.sqrt(2) * cell:
            assert hit[i] == 0.0, (o.name, dist, hit[i])
    assert np.all(hit <= 1.0)


def test_direct_sum_matches_fft_convolution(room):
    """The per-object direct sum equals the FFT convolution of the visit field with the limb kernel."""
    spec, scene, out, load, names = room
    walk, origin, visits, dirs = (np.asarray(x, np.float64) for x in human._maps(scene, PARAMS, CFG))
    cell = human._pool_factor(CFG) * CFG.grid.voxel_size_m
    h = CFG.human
    rmap = human.limb_rate_map(visits, dirs, cell, BODY.hand, h.hand_reach_m, h.hand_radius_m)
    rng = np.random.default_rng(0)
    X, Y = visits.shape
    ij = rng.integers([10, 10], [X - 10, Y - 10], size=(20, 2))
    pts = origin[None] + (ij + 0.5) * cell
    direct = np.asarray(human.limb_hits(jnp.asarray(pts, jnp.float32), jnp.zeros((20, 8)), jnp.asarray(visits,
                        jnp.float32), jnp.asarray(dirs, jnp.float32), jnp.asarray(origin, jnp.float32), cell,
                        BODY.hand.lateral_offset, h.hand_reach_m, h.hand_radius_m)).sum(1)
    np.testing.assert_allclose(direct, rmap[ij[:, 0], ij[:, 1]], rtol=1e-3, atol=1e-6)
    assert direct.max() > 0.01


def test_no_walkable_floor_is_one_line_error():
    d = {"name": "closet", "room": {"size": [0.3, 0.3]}, "furniture": [],
         "objects": [_cup("c", [0.0, 0.0], support="floor")]}
    spec = parse_scene(d)
    with pytest.raises(InputError) as e:
        human.check_walkable(spec, CFG)
    msg = str(e.value)
    assert "walkable" in msg and "\n" not in msg
    # a room with floor passes and counts its cells
    assert human.check_walkable(parse_scene(ROOM), CFG) > 100


def test_figures(tmp_path, room):
    spec = parse_scene({"name": "small", "room": {"size": [2.0, 2.0]},
                        "furniture": [{"name": "table", "type": "table", "pos": [0.0, 0.0],
                                       "size": [0.6, 0.5], "height": 0.75}],
                        "objects": [_cup("c", [0.2, 0.2])]})
    files = human.write_figures(tmp_path, spec, CFG, PARAMS)
    assert [f.name for f in files] == ["human_primary.png", "human_limbs.png"]
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 5000


def test_oracle_dev_agreement():
    root = DATA / "oracle_dev"
    if not (root / "scenes").exists():
        pytest.skip(f"{root} is absent: the shared dev oracle (../shared/data/oracle_dev) is needed")
    pred, truth = [], []
    for p in sorted((root / "scenes").glob("scene_*.json")):
        spec = load_scene_json(p)
        out = score_jit(build_scene(spec, CFG, SHAPES), PARAMS, CFG, ("human",))["human"]
        tr = json.loads((root / "truth" / p.name).read_text())["fields"]["human"]
        for i, o in enumerate(spec.objects):
            pred.append(float(out.p_fall[i]))
            truth.append(tr[o.name]["p_fall"])
    pred, truth = np.array(pred), np.array(truth)
    assert len(pred) == 64
    rho, a = spearman(pred, truth), auc(truth > 0, pred)
    print(f"human field vs dev oracle: Spearman {rho:.3f}, AUC(sim P(fall) > 0) {a:.3f}")
    assert a >= 0.85 and rho >= 0.6, (rho, a)


def test_a_struck_ball_keeps_five_sevenths_of_the_blow_for_rolling(room):
    """The human field's sliding work on a ball is mobility (5/7) x the blow's translational work (friction
    turns the rest into spin); its tipping work is unchanged (and meets no finite barrier). Checked on the
    room's cups by declaring them balls in the geometry: the same blows, the sliding work x 5/7."""
    spec, scene, out, load, names = room
    geom = object_geometry(scene, PARAMS, CFG.physics.n_directions)
    as_balls = geom._replace(mobility=jnp.where(scene.objects.valid, 5.0 / 7.0, 1.0),
                             ball=scene.objects.valid)
    hf = jax.jit(human.human_field, static_argnames=("cfg",))
    rolled = hf(scene, as_balls, PARAMS, CFG)
    v = np.asarray(scene.objects.valid)  # (padding rows carry dummy work at zero weight)
    assert float(np.max(np.asarray(load.w_slide)[v])) > 0.0
    np.testing.assert_allclose(np.asarray(rolled.w_slide)[v], 5.0 / 7.0 * np.asarray(load.w_slide)[v],
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(rolled.w_tip)[v], np.asarray(load.w_tip)[v], rtol=1e-6)

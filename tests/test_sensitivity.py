"""Sensitivity: placement advice for a flagged edge cup (checked on independently rebuilt scenes), the honest
"no safe place" answer, d risk / d Params and d risk / d position against finite differences (float64),
CLI."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax import cli
from fallrisk_jax.commands.sensitivity import sensitivity_main
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import Params, from_physical, init_params
from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting import sensitivity
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene

FIELDS = ("earthquake",)
# the cup (friction 0.2, 3 cm radius, 16 cm tall) is flagged 3.5 cm from the edge and safe further in. At
# 0.55 g, not 0.7 g as before: a toppled cylinder now rolls freely off its table with the probability that the
# rest of the quake carries it there (fields.lying_roll_off, checked against MuJoCo), and at 0.7 g that is
# ~0.22 even from this 1.2 x 0.8 table's centre, so no place on it was safe (at 0.55 g: 0.04 at the centre,
# 0.34 at the edge; at 0.6 g the projected descent stalls and only the lattice finds a safe place)
PGA = 0.55
SCENE = {"name": "edge", "furniture": [{"name": "table", "type": "box", "pos": [0, 0], "yaw_deg": 0,
                                        "size": [1.2, 0.8, 0.75], "open_sides": ["-y", "+x", "+y", "-x"]}],
         "objects": [{"name": "cup", "shape": "cylinder", "radius": 0.03, "height": 0.16, "support": "table",
                      "at": [0.565, 0.0], "yaw_deg": 0, "friction": 0.2},
                     {"name": "box", "shape": "box", "size": [0.3, 0.3, 0.1], "support": "table",
                      "at": [-0.2, 0.0], "yaw_deg": 0}]}


def scene_with_cup_at(cfg, xy, dtype=jnp.float32):
    d = json.loads(json.dumps(SCENE))
    d["objects"][0]["at"] = [float(xy[0]), float(xy[1])]
    return build_scene(parse_scene(d), cfg, dtype=dtype)


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(None, {"earthquake.pga_g": PGA})  # the CLI test's config file gives the same Config
    spec = parse_scene(SCENE)
    return cfg, spec, build_scene(spec, cfg), init_params(cfg)


def p_fresh(cfg, params, xy):
    """p_fall of the cup placed at ``xy`` (table frame) in a scene rebuilt from JSON: independent of the
    advice's shifted-object / one-object evaluation."""
    return float(np.asarray(sensitivity.p_obj_jit(params, scene_with_cup_at(cfg, xy), cfg, FIELDS))[0])


def test_advice_moves_edge_cup_inward(setup):
    cfg, spec, scene, params = setup
    thr = cfg.risk.flag_p_fall
    p0 = np.asarray(sensitivity.p_obj_jit(params, scene, cfg, FIELDS))
    assert p0[0] >= thr and p0[1] < thr  # the cup is flagged, the box is not
    adv = sensitivity.advise(spec, scene, params, cfg, FIELDS)
    assert [a["object"] for a in adv] == ["cup"]
    a = adv[0]
    assert a["resolved"] and a["p_fall_after"] < thr < a["p_fall"]
    assert a["method"] == "gradient"  # the projected descent found it (the lattice is only the fallback)
    dx, dy = a["move_xy"]
    assert dx < -0.02 and abs(dy) < 0.5 * abs(dx)  # inward, away from the near (+x) edge
    assert "move cup" in a["advice"] and "toward the table's centre" in a["advice"]
    # the advised place is safe when scored independently, with the p_fall the advice quotes
    new = (0.565 + dx, dy)
    p_new = p_fresh(cfg, params, new)
    assert p_new < thr and p_new == pytest.approx(a["p_fall_after"], abs=1e-3)
    # and the cup's base is still fully on the table
    assert new[0] + 0.03 <= 0.6 + 1e-6 and abs(new[1]) + 0.03 <= 0.4 + 1e-6
    # nearest: half-way there is still above the advice's target (0.9 x threshold)
    assert p_fresh(cfg, params, (0.565 + dx / 2, dy / 2)) >= sensitivity.ADVICE_MARGIN * thr


def test_lattice_search_takes_over_when_descent_stalls(setup):
    cfg, spec, scene, params = setup
    thr = cfg.risk.flag_p_fall
    # a stalled descent (traced lr: no recompile)
    (a,) = sensitivity.advise(spec, scene, params, cfg, FIELDS, lr=0.0)
    assert a["resolved"] and a["method"] == "grid"
    dx, dy = a["move_xy"]
    assert dx < -0.02
    assert p_fresh(cfg, params, (0.565 + dx, dy)) < thr


def test_advice_says_when_no_place_is_safe(setup):
    cfg, spec, scene, _ = setup
    thr = cfg.risk.flag_p_fall
    strong = from_physical({"pga_g": 1.0}, base=init_params(cfg))  # a Params leaf: same compiled search
    adv = sensitivity.advise(spec, scene, strong, cfg, FIELDS)
    assert [a["object"] for a in adv] == ["cup"]
    a = adv[0]
    assert not a["resolved"] and "no place on table" in a["advice"] and a["p_fall_after"] >= thr
    # independently: the tall cup topples (and rolls off) wherever it stands on this table at 1 g
    for xy in [(0.0, 0.0), (-0.5, 0.3), (0.3, -0.2), (0.565, 0.0)]:
        assert p_fresh(cfg, strong, xy) >= thr


def test_projection_is_exact():
    # unit square x, y in [0, 1] as half-planes; nearest points known in closed form
    n = jnp.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    b = jnp.array([0.0, 1.0, 1.0, 0.0])
    proj = jax.jit(sensitivity.project)
    for p, q in [((0.5, 0.5), (0.5, 0.5)), ((2.0, 0.3), (1.0, 0.3)), ((2.0, 3.0), (1.0, 1.0)),
                 ((-1.0, -2.0), (0.0, 0.0)), ((0.2, -0.5), (0.2, 0.0))]:
        x, ok = proj(jnp.array(p), n, b)
        assert bool(ok)
        np.testing.assert_allclose(np.asarray(x), q, atol=1e-6)
    _, ok = proj(jnp.array([0.5, 0.5]), n, jnp.array([0.0, -0.5, 1.0, 0.0]))  # x <= -0.5, x >= 0
    assert not bool(ok)


def test_gradients_match_finite_differences():
    with jax.enable_x64(True):
        cfg = load_config(None, {"earthquake.pga_g": PGA})
        f64 = jnp.float64
        scene = scene_with_cup_at(cfg, (0.565, 0.0), f64)
        params = init_params(cfg, dtype=f64)
        g = sensitivity.param_gradients(scene, params, cfg, FIELDS)
        _, gr = sensitivity.position_gradients(scene, params, cfg, FIELDS)

        def risk(p, sc=scene):
            return np.asarray(sensitivity.p_obj_jit(p, sc, cfg, FIELDS, "risk_J"))

        h = 1e-5
        nonzero = 0
        for leaf in Params._fields:
            up = params._replace(**{leaf: getattr(params, leaf) + h})
            dn = params._replace(**{leaf: getattr(params, leaf) - h})
            fd = (risk(up) - risk(dn)) / (2 * h)
            np.testing.assert_allclose(g[leaf][:2], fd[:2], rtol=1e-4, atol=1e-9, err_msg=leaf)
            nonzero += int(np.abs(fd[0]) > 1e-6)
        assert nonzero >= 4  # mass, friction, tau and pga all move the cup's risk
        assert abs(g["log_wind_speed"][0]) == 0.0  # the earthquake field has no wind in it

        # d risk / d position: central differences on scenes rebuilt with the cup's "at" shifted (same
        # compiled risk function: one padded shape)
        hx = 1e-5
        c = np.array([0.565, 0.0])
        for axis in (0, 1):
            e = np.eye(2)[axis] * hx
            fd = (risk(params, scene_with_cup_at(cfg, c + e, f64))
                  - risk(params, scene_with_cup_at(cfg, c - e, f64))) / (2 * hx)
            np.testing.assert_allclose(gr[:, axis], fd[:2], rtol=1e-4, atol=1e-9, err_msg=str(axis))
        assert gr[0, 0] > 0  # towards the near edge is riskier
        assert abs(gr[0, 1]) < 1e-3 * gr[0, 0]  # the cup sits on the table's x axis: no pull sideways


def _files(tmp_path, scene=SCENE):
    (tmp_path / "s.json").write_text(json.dumps(scene))
    (tmp_path / "c.toml").write_text(f"[earthquake]\npga_g = {PGA}\n")
    return str(tmp_path / "s.json"), str(tmp_path / "c.toml")


def test_cli_writes_table_plot_and_advice(tmp_path, capsys, setup):
    s, c = _files(tmp_path)
    rc = cli.main(["sensitivity", s, "--field", "earthquake", "--out", str(tmp_path / "o"), "--config", c])
    assert rc == 0
    out = capsys.readouterr().out
    assert "move cup" in out and "log_pga_g" in out
    d = json.loads((tmp_path / "o" / "sensitivity.json").read_text())
    assert d["objects"] == ["cup", "box"] and d["advice"][0]["resolved"]
    assert set(d["param_gradients"]) == set(Params._fields) and len(d["d_p_fall_d_xy"]) == 2
    rows = (tmp_path / "o" / "sensitivity.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith("cup,")
    assert (tmp_path / "o" / "param_gradients.png").stat().st_size > 1000
    # the table's numbers are the gradients of the scene the test builds itself
    cfg, _, scene, params = setup
    g = sensitivity.param_gradients(scene, params, cfg, FIELDS)
    np.testing.assert_allclose(d["param_gradients"]["log_pga_g"], g["log_pga_g"][:2], rtol=1e-5)


@pytest.mark.parametrize("args,match", [
    (["missing.json"], "no such file"),
    (["{scene}", "--field", "lava"], "unknown field 'lava'"),
    (["{empty}"], "no objects"),
])
def test_cli_bad_input_is_one_line(tmp_path, capsys, args, match):
    s, _ = _files(tmp_path)
    empty = tmp_path / "e.json"
    empty.write_text(json.dumps({"name": "e", "furniture": [], "objects": []}))
    argv = [a.format(scene=s, empty=str(empty)) for a in args]
    argv = [str(tmp_path / a) if a == "missing.json" else a for a in argv]
    with pytest.raises(InputError, match=match) as e:
        sensitivity_main(argv)
    assert "\n" not in str(e.value)
    assert cli.main(["sensitivity"] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err

"""Calibration: recovery of known Params from generated data, one trace per setting, params.json errors."""
import json
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.commands.fit import fit_main
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import PARAMS, Joint, Space, from_physical, init_params, to_physical
from fallrisk_jax.errors import InputError
from fallrisk_jax.fitting import calibrate
from fallrisk_jax.fitting.rankings import Judgment, Pair, scenes_index
from fallrisk_jax.scene.spec import parse_scene

FIELDS = ("wind",)
# the recovery needs the wind field (its drag does not scale with mass, so mass is identifiable); 10 cm
# voxels keep its five shelter rays' march cheap (the data are generated with the same config; the wind's
# old n x n ray lattice, here 2 x 2, is now the reference's fixed five rays)
FAST = {"grid.voxel_size_m": 0.1}
FAST_TOML = "[grid]\nvoxel_size_m = 0.1\n"


def synthetic_scene(i: int):
    return parse_scene(_scene_dict(i))


def _scene_dict(i: int) -> dict:
    """A table with five objects of different shapes, densities, frictions and places (deterministic)."""
    objs = []
    for j in range(5):
        o = {"name": f"o{j}", "support": "table",
             "at": [-0.45 + 0.2 * j + 0.03 * i, 0.3 - ((0.05 * (j + i)) % 0.35)],
             "yaw_deg": 0, "density": 300 + 100 * j, "friction": (0.15, 1.5, 0.3, 1.2, 0.5)[(i + j) % 5]}
        if j % 2:
            o.update(shape="box", size=[0.1, 0.1, 0.2 + 0.05 * j])
        else:
            o.update(shape="cylinder", radius=0.04 + 0.01 * j, height=0.15 + 0.06 * ((i + j) % 4))
        objs.append(o)
    return {"name": f"syn{i}", "furniture": [
        {"name": "table", "type": "box", "pos": [0, 0], "yaw_deg": 0, "size": [1.2, 0.8, 0.75],
         "open_sides": ["-y", "+x", "+y", "-x"]}], "objects": objs}


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(None, FAST)
    specs = [synthetic_scene(i) for i in range(4)]
    scenes = calibrate.batch_scenes(specs, cfg)
    truth = from_physical({"friction_scale": 0.7, "mass_scale": 1.5}, base=init_params(cfg))
    p = np.asarray(calibrate.model_p_jit(truth, scenes, cfg, FIELDS))
    return cfg, specs, scenes, truth, p


def generated_data(specs, p, T=1.0, n=500):
    """Expected panel data from the true model: judgments (share = p) and Bradley-Terry pair counts."""
    juds, pairs = [], []
    pc = np.clip(p, calibrate.EPS, 1 - calibrate.EPS)
    s = np.log(pc) - np.log1p(-pc)
    for b, spec in enumerate(specs):
        names = [o.name for o in spec.objects]
        for k, nm in enumerate(names):
            juds.append(Judgment(spec.name, nm, float(p[b, k]), n))
        for a in range(len(names)):
            for c in range(a + 1, len(names)):
                wa = int(round(1000 / (1 + math.exp(-(s[b, a] - s[b, c]) / T))))  # of 1000 participants
                pairs += [Pair("p", spec.name, names[a], names[c])] * wa
                pairs += [Pair("p", spec.name, names[c], names[a])] * (1000 - wa)
    return pairs, juds


def test_generated_probabilities_are_informative(setup):
    # the synthetic panel must not be degenerate: objects spread over (0.05, 0.95)
    _, _, _, _, p = setup
    assert p.min() < 0.2 and p.max() > 0.6


def test_recovers_friction_and_mass_within_10_percent(setup):
    cfg, specs, scenes, truth, p = setup
    pairs, juds = generated_data(specs, p)
    data = calibrate.encode(pairs, juds, [s.name for s in specs], scenes_index(specs))
    start = init_params(cfg)  # friction 1, mass 1
    before = calibrate.TRACE_COUNT
    fitted, losses = calibrate.fit(start, scenes, data, cfg, FIELDS, ["friction_scale", "mass_scale"],
                                   steps=30)
    assert calibrate.TRACE_COUNT - before == 1  # the step was traced once for 30 steps
    phys = to_physical(fitted)
    assert abs(phys["friction_scale"] - 0.7) / 0.7 < 0.10, phys
    assert abs(phys["mass_scale"] - 1.5) / 1.5 < 0.10, phys
    assert losses[-1] < losses[0]
    # frozen leaves did not move
    for name in ("tau", "wind_speed_ms", "restitution", "pga_g"):
        assert phys[name] == pytest.approx(to_physical(start)[name], rel=1e-6)

    # pairs alone (rankings only: judgments weighted 0) also identify them
    data_p = calibrate.with_weights(data, np.ones(data.pair_w.shape[0]), np.zeros(data.jud_w.shape[0]))
    fp, _ = calibrate.fit(start, scenes, data_p, cfg, FIELDS, ["friction_scale", "mass_scale"], steps=30)
    php = to_physical(fp)
    assert abs(php["friction_scale"] - 0.7) / 0.7 < 0.10, php
    assert abs(php["mass_scale"] - 1.5) / 1.5 < 0.10, php
    # same shapes, same setting: no retrace for a second data set
    assert calibrate.TRACE_COUNT - before == 1


def test_bounds_are_enforced(setup):
    cfg, specs, scenes, _, p = setup
    # data that wants an absurdly slippery world: every object always falls (same shapes as above: no retrace)
    pairs, _ = generated_data(specs, p)
    juds = [Judgment(s.name, o.name, 1.0, 100) for s in specs for o in s.objects]
    data = calibrate.encode(pairs, juds, [s.name for s in specs], scenes_index(specs))
    data = calibrate.with_weights(data, np.zeros(data.pair_w.shape[0]), np.ones(data.jud_w.shape[0]))
    fitted, _ = calibrate.fit(init_params(cfg), scenes, data, cfg, FIELDS, ["friction_scale"], steps=20)
    f = to_physical(fitted)["friction_scale"]
    assert f >= 0.1 * (1 - 1e-5)  # BOUNDS lower edge
    assert f < 0.5


def test_unknown_names_in_data(setup):
    cfg, specs, _, _, _ = setup
    idx = scenes_index(specs)
    with pytest.raises(InputError, match="nope"):
        calibrate.encode([Pair("p", "syn0", "o0", "nope")], [], [s.name for s in specs], idx)
    with pytest.raises(InputError, match="other_scene"):
        calibrate.encode([], [Judgment("other_scene", None, 0.5, 3)], [s.name for s in specs], idx)
    with pytest.raises(InputError, match="unknown parameter"):
        calibrate.fit_mask(["friction"])


@pytest.mark.parametrize("content,match", [
    ({"params": {"friction_scale": 0.7, "gravity": 9.8}}, "unknown parameter 'gravity'"),
    ({"params": {"friction_scale": 50.0}}, "outside its bounds"),
    ({"params": {"tau": "soft"}}, "must be a number"),
    ({"params": {"restitution": 1.5}}, "outside its bounds"),
    ({"params": {"pga_g": 0.0}}, "outside its bounds"),
    ({"params": {"speed_noise": 0.3}}, "unknown parameter 'speed_noise'"),  # Physion's own leaf
    ({"friction_scale": 0.7}, "expected a JSON object"),
])
def test_bad_params_json(tmp_path, content, match):
    f = tmp_path / "params.json"
    f.write_text(json.dumps(content))
    with pytest.raises(InputError, match=match) as e:
        calibrate.load_params_json(f, load_config(None))
    assert "\n" not in str(e.value)


def test_params_json_round_trip(tmp_path):
    cfg = load_config(None)
    vals = {"friction_scale": 0.7, "motion_scale": 2.0, "restitution": 0.3, "wind_speed_ms": 12.0}
    p = from_physical(vals, base=init_params(cfg))
    calibrate.write_params_json(tmp_path / "p.json", p, ["friction_scale"])
    q = calibrate.load_params_json(tmp_path / "p.json", cfg)
    for k, v in vals.items():
        assert to_physical(q)[k] == pytest.approx(v, rel=1e-5)
    assert float(q.restitution) == pytest.approx(0.3, rel=1e-5)
    assert float(q.wind_speed) == pytest.approx(12.0, rel=1e-5)
    with pytest.raises(InputError, match="not valid JSON"):
        (tmp_path / "e.json").write_text("")
        calibrate.load_params_json(tmp_path / "e.json", cfg)


def test_fit_main_cli(tmp_path, setup):
    cfg, specs, _, _, p = setup
    sd = tmp_path / "scenes"
    sd.mkdir()
    rows = ["scene,object,p_yes,n_raters"]
    for b, s in enumerate(specs):
        for k, o in enumerate(s.objects):
            rows.append(f"{s.name},{o.name},{p[b, k]:.4f},200")
    (tmp_path / "j.csv").write_text("\n".join(rows) + "\n")
    for i in range(4):
        (sd / f"syn{i}.json").write_text(json.dumps(_scene_dict(i)))
    (tmp_path / "fast.toml").write_text(FAST_TOML)
    rc = fit_main([str(tmp_path / "j.csv"), "--scenes", str(sd), "--out", str(tmp_path / "o" / "params.json"),
                             "--config", str(tmp_path / "fast.toml"),
                             "--fit", "friction_scale", "--field", "wind", "--folds", "2", "--steps", "15",
                             "--method", "adam", "--lr", "0.1"])
    assert rc == 0
    d = json.loads((tmp_path / "o" / "params.json").read_text())
    assert set(d["params"]) >= {"friction_scale", "mass_scale"}
    cv = json.loads((tmp_path / "o" / "cv.json").read_text())
    assert len(cv["folds"]) == 2 and "pearson" in cv["pooled"]
    assert (tmp_path / "o" / "fit_heldout_scatter.png").stat().st_size > 1000
    # bad inputs through the CLI: an empty file, a tie, a participant with one object, an unknown scene
    bad = {"empty": ("", "empty"),
           "tie": ("participant,scene,order\np1,syn0,o0=o1>o2\n", "tie"),
           "one": ("participant,scene,order\np1,syn0,o0\n", "only 1 object"),
           "unk": ("participant,scene,order\np1,syn9,o0>o1\n", "unknown scene")}
    for name, (text, msg) in bad.items():
        (tmp_path / f"{name}.csv").write_text(text)
        with pytest.raises(InputError, match=msg):
            fit_main([str(tmp_path / f"{name}.csv"), "--scenes", str(sd), "--out", str(tmp_path / "x.json")])


def test_any_of_is_the_union_of_independent_events():
    from itertools import product
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (3, 4))
    # enumerate every outcome of the 4 independent events: P(at least one) by brute force
    for row, q in zip(p, np.asarray(calibrate.any_of(p, axis=-1)), strict=True):
        brute = sum(np.prod([r if o else 1 - r for r, o in zip(row, out, strict=True)])
                    for out in product((0, 1), repeat=4) if any(out))
        assert q == pytest.approx(brute, rel=1e-5)
    np.testing.assert_allclose(calibrate.any_of(p, axis=0), 1 - np.prod(1 - p, axis=0), rtol=1e-6)
    assert float(calibrate.any_of(np.zeros(5))) == 0.0


def test_engine_loss_gradient_matches_finite_differences(setup):
    """jax.test_util.check_grads of the calibration loss w.r.t. every Params leaf (wind field), in float64
    (eps 1e-4, rtol 1e-3): in float32 the eps = 1e-2 that rounding needs leaves a ~6 % truncation error in
    some random directions, which no tolerance separates from a wrong gradient."""
    from jax.test_util import check_grads

    from fallrisk_jax.engine.pipeline import stack_scenes
    from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes

    cfg, specs, _, truth, p = setup
    pairs, juds = generated_data(specs, p, n=50)
    with jax.enable_x64(True):
        sh = common_shapes([needed_shapes(s, cfg) for s in specs])
        scenes = stack_scenes([build_scene(s, cfg, sh, dtype=jnp.float64) for s in specs])
        data = calibrate.encode(pairs[::50], juds, [s.name for s in specs], scenes_index(specs))
        data = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64) if x.dtype == jnp.float32 else x, data)
        # (dtype: from_physical casts to float32 unless told; the leaves were float32 here, so the
        # finite-difference steps of 1e-4 on log_wind_speed ~2.5 were rounded by up to 0.2 %, which the
        # wind's sharper indicator (engine.wind.wind_tau) made visible)
        start = from_physical({"friction_scale": 0.9, "mass_scale": 1.2, "tau": 0.3},
                              base=init_params(cfg, dtype=jnp.float64), dtype=jnp.float64)
        f = jax.jit(lambda q: calibrate.loss_fn(q, scenes, data, cfg, FIELDS))
        assert f(start).dtype == jnp.float64
        check_grads(f, (start,), order=1, modes=("rev",), eps=1e-4, atol=1e-6, rtol=1e-3)


class Gain(NamedTuple):
    log_gain: jax.Array


GAIN = Space(Gain, {"gain": ("log_gain", math.log, math.exp)}, {"gain": (0.1, 1.5)})


@dataclass(frozen=True)
class ToyModel:
    """p = sigmoid(gain x + log motion_scale): a model over (Params, Gain) with no engine in it."""

    def __call__(self, theta, x):
        params, g = theta
        return jax.nn.sigmoid(jnp.exp(g.log_gain) * x + params.log_motion_scale)


TOY_X = jnp.asarray(np.linspace(-2, 2, 12).reshape(3, 4), jnp.float32)  # 3 "scenes" of 4 "objects"
TOY_NAMES = [f"s{i}" for i in range(3)]


def toy_data(p):
    """Judgments of 1000 raters each, ``p [3, 4]`` the share saying yes, for the toy model's 3 x 4 objects."""
    objects = {n: [f"o{j}" for j in range(4)] for n in TOY_NAMES}
    return calibrate.encode([], [Judgment(n, f"o{j}", float(p[i, j]), 1000) for i, n in enumerate(TOY_NAMES)
                                 for j in range(4)], TOY_NAMES, objects)


def test_fit_model_on_a_joint_space_recovers_and_respects_bounds(setup):
    cfg = setup[0]
    space = Joint(PARAMS, GAIN)
    x = TOY_X
    start = (init_params(cfg), GAIN.from_physical({"gain": 0.5}))
    data_for = toy_data

    truth = space.from_physical({"gain": 1.2, "motion_scale": 1.6}, base=start)
    fitted, losses = calibrate.fit_model(start, ToyModel(), x, data_for(np.asarray(ToyModel()(truth, x))),
                                         ["gain", "motion_scale"], space, steps=30)
    phys = space.to_physical(fitted)
    assert phys["gain"] == pytest.approx(1.2, rel=0.02)
    assert phys["motion_scale"] == pytest.approx(1.6, rel=0.02)
    assert losses[-1] < 1e-3 < losses[0]
    for n in ("tau", "friction_scale", "pga_g"):  # frozen leaves did not move
        assert phys[n] == pytest.approx(space.to_physical(start)[n], rel=1e-6)
    # data that want a gain of 3 (beyond its upper bound 1.5): the fit stops on the bound
    far = data_for(1.0 / (1.0 + np.exp(-3.0 * np.asarray(x))))
    for method in ("lbfgs", "adam"):
        fitted, _ = calibrate.fit_model(start, ToyModel(), x, far, ["gain"], space, steps=40, lr=0.2,
                                        method=method)
        assert space.to_physical(fitted)["gain"] == pytest.approx(1.5, rel=1e-5), method
    with pytest.raises(InputError, match="unknown parameter 'gravity'"):
        calibrate.fit_model(start, ToyModel(), x, far, ["gain", "gravity"], space)


def test_tol_stops_at_convergence_with_the_full_runs_answer(setup):
    """``tol`` ends the fit once the loss is flat for ``patience`` steps, at the same optimum as all steps."""
    cfg, specs, scenes, _, p = setup
    pairs, juds = generated_data(specs, p)
    data = calibrate.encode(pairs, juds, [s.name for s in specs], scenes_index(specs))
    start = init_params(cfg)
    names = ["friction_scale", "mass_scale"]
    full, lf = calibrate.fit(start, scenes, data, cfg, FIELDS, names, steps=30)
    early, le = calibrate.fit(start, scenes, data, cfg, FIELDS, names, steps=30, tol=1e-6)
    assert len(lf) == 31 and 5 <= len(le) < 31, (len(le), le)  # the start, 30 steps' iterates
    # the same steps, only fewer (the last entry is the last iterate's loss from a forward pass alone, which
    # XLA may fuse apart from the step's value_and_grad: float32 rounding)
    assert le[:-1] == lf[: len(le) - 1]
    assert le[-1] == pytest.approx(lf[len(le) - 1], rel=1e-6)
    tail = le[-4:]
    assert max(abs(a - b) for a, b in zip(tail, tail[1:], strict=False)) <= 1e-6 * max(1.0, abs(le[-1]))
    pf, pe = to_physical(full), to_physical(early)
    for n in names:
        assert pe[n] == pytest.approx(pf[n], rel=1e-3), (pe, pf)


def test_fit_returns_its_best_iterate_not_its_last(setup):
    """Adam at a step size that overshoots ends above where it has been; the fit returns the iterate of the
    lowest loss (``losses[k]``: the loss at iterate ``k``, the last included), which an independent evaluation
    of the loss confirms."""
    space, x = Joint(PARAMS, GAIN), TOY_X
    start = (init_params(setup[0]), GAIN.from_physical({"gain": 0.2}))
    data = toy_data(np.asarray(ToyModel()(space.from_physical({"gain": 0.8}, base=start), x)))
    fitted, losses = calibrate.fit_model(start, ToyModel(), x, data, ["gain"], space, steps=12, lr=1.5,
                                         method="adam")
    assert len(losses) == 13
    assert losses[-1] > min(losses) + 1e-4, losses  # the overshoot this test needs
    got = float(calibrate.loss_of(ToyModel()(fitted, x), data, 1.0))
    assert got == pytest.approx(min(losses), abs=1e-6)  # float32, jitted step vs eager: 3e-8 seen

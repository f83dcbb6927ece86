"""MuJoCo validator: physical sanity on small scenes (few trials, one process)."""
import pytest

pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")

from fallrisk_jax.errors import InputError  # noqa: E402
from fallrisk_jax.sim import SceneSim, parse_field, quake_accel, simulate, wilson  # noqa: E402
from fallrisk_jax.spec import parse_scene  # noqa: E402

import numpy as np  # noqa: E402


def table(name, x):
    return {"name": name, "type": "table", "pos": [x, 0.0], "size": [0.8, 0.6], "height": 0.75}


def test_quake_signal_peak_and_envelope():
    a = quake_accel(np.random.default_rng(0), 0.5)
    mag = np.hypot(a[:, 0], a[:, 1])
    assert mag.max() == pytest.approx(0.5 * 9.81)
    assert mag[-5:].max() < 0.05 * mag.max()  # decays to 0 at 3 s
    assert mag[:10].max() < 0.1 * mag.max()  # ramps up from 0


def test_cup_in_middle_never_falls_in_mild_quake():
    spec = parse_scene({"furniture": [table("t", 0.0)],
                        "objects": [{"name": "cup", "shape": "cylinder", "radius": 0.04, "height": 0.1,
                                     "support": "t", "at": [0, 0]}]})
    r = simulate(spec, "earthquake_0.3g", trials=8, seed=0, workers=1, progress=False)
    assert r["cup"][0] == 0.0
    assert r["cup"][1] == 0.0 and r["cup"][2] == pytest.approx(wilson(0, 8)[1])


def test_tall_bottle_at_edge_falls_more_than_flat_book():
    spec = parse_scene({"furniture": [table("t1", 0.0), table("t2", 2.0)],
                        "objects": [{"name": "bottle", "shape": "cylinder", "radius": 0.03, "height": 0.3,
                                     "support": "t1", "at": [0.36, 0.0]},
                                    {"name": "book", "shape": "box", "size": [0.2, 0.15, 0.03],
                                     "support": "t2", "at": [0.28, 0.0]}]})
    r = simulate(spec, "earthquake_0.7g", trials=16, seed=1, workers=1, progress=False)
    assert r["bottle"][0] > r["book"][0]
    assert r["bottle"][0] >= 0.25


def test_fall_counts_object_pushed_off_its_support():
    # a box overhanging its table by 70 % of its length falls (off the support) without any disturbance
    spec = parse_scene({"furniture": [table("t", 0.0)],
                        "objects": [{"name": "b", "shape": "box", "size": [0.2, 0.1, 0.1], "support": "t",
                                     "at": [0.44, 0.0]}]})
    sim = SceneSim(spec, parse_field("human"))
    fell, _ = sim.undisturbed()
    assert fell[0]


def test_human_skip_is_exact():
    # an object far from every edge cannot be reached: every trial equals the undisturbed outcome
    spec = parse_scene({"furniture": [{"name": "t", "type": "table", "pos": [0, 0], "size": [3.0, 3.0]}],
                        "objects": [{"name": "c", "shape": "cylinder", "radius": 0.04, "height": 0.1,
                                     "support": "t", "at": [0, 0]}]})
    sim = SceneSim(spec, parse_field("human"))
    for s in np.random.SeedSequence(0).spawn(5):
        assert sim._human_plan(np.random.default_rng(s)) is None


def test_wilson_and_field_errors():
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    with pytest.raises(InputError, match="unknown field"):
        parse_field("tornado")
    with pytest.raises(InputError, match="derived"):
        parse_field("human_x100_derived")
    assert parse_field("earthquake_0.7g").params["pga_g"] == 0.7
    assert parse_field("wind_15").params["speed"] == 15.0

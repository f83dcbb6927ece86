"""Parameter recovery against MuJoCo: ``fallrisk fit`` on judgments the validator produced.

``tests/test_calibrate.py`` recovers Params from data the engine itself generated; here the data come from an
independent reference, the MuJoCo validator under the reference wind (``tests/validator_panel``: eight squat
boxes a room, three rooms, 60 trials an object, two worlds whose frictions differ by x 0.7). The engine is
told the base frictions and fits ``friction_scale``. What it must find:

* on the base world, about 1 (within 25 %: the closed-form wind is not the simulator, so a bias of its
  own is allowed, and reported by the assert's message); from a start below and above, within 5 % of it;
* on the slippery world, less than 0.9 x what it found on the base world, and 0.7 x within 10 %: whatever
  the model's bias, a world that is 30 % more slippery must read as one (measured: base 1.224 from every
  start, slippery 0.908-0.930, ratio 0.74; with the wind field before the reference shelter rays the
  slippery fit was 0.5-0.55 x: neighbours sheltered each other for good). Since the shelter rays are cast
  exactly (as the validator's mj_ray) the base world reads 1.003 from 0.6 and 1.035 from 1.6: the loss's
  minimum is at the truth, and the gust samples' soft steps leave a shallow second one at 1.035 (loss 0.01599
  against 0.01588 at 1.0, 0.01608 between them) where the fit from above stops; before, both starts ended
  at 1.224 (within 2 % of each other), 22 % from the truth;
* the value through the CLI that the Python fit finds.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from fallrisk_jax.commands.fit import fit_main
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params, to_physical
from fallrisk_jax.fitting import calibrate
from fallrisk_jax.fitting.rankings import Judgment, scenes_index
from fallrisk_jax.scene.spec import parse_scene
from tests.validator_panel import make_panel

pytestmark = pytest.mark.slow
FAST = {"grid.voxel_size_m": 0.1}
FAST_TOML = "[grid]\nvoxel_size_m = 0.1\n"


@pytest.fixture(scope="module")
def panel():
    doc = json.loads(make_panel.PANEL.read_text())
    assert doc["field"] == make_panel.FIELD and doc["trials"] == make_panel.TRIALS, \
        "panel.json is stale: run python tests/validator_panel/make_panel.py"
    cfg = load_config(None, FAST)
    specs = [parse_scene(make_panel.room(i)) for i in range(make_panel.N_ROOMS)]  # the base frictions
    return doc, cfg, specs, calibrate.batch_scenes(specs, cfg)


def judgments(doc: dict, world: str) -> list[Judgment]:
    n = doc["trials"]
    return [Judgment(room, name, bits.count("1") / n, n)
            for room, objs in sorted(doc["outcomes"][world].items()) for name, bits in sorted(objs.items())]


def fit_friction(panel, world: str, start: float) -> tuple[float, list[float]]:
    doc, cfg, specs, scenes = panel
    data = calibrate.encode([], judgments(doc, world), [s.name for s in specs], scenes_index(specs))
    theta0 = from_physical({"wind_speed_ms": 12.0, "friction_scale": start}, base=init_params(cfg))
    fitted, losses = calibrate.fit(theta0, scenes, data, cfg, ("wind",), ["friction_scale"], steps=40,
                                   tol=1e-7)
    return to_physical(fitted)["friction_scale"], losses


def test_the_panel_is_what_the_validator_gives():
    """The stored outcomes are the validator's: the first trials of room 0 re-simulated with the same seeds
    give the same outcomes (MuJoCo is deterministic on one build; 5 % may flip across CPUs)."""
    doc = json.loads(make_panel.PANEL.read_text())
    k = 6
    fresh = make_panel.outcomes(parse_scene(make_panel.room(0)), k, doc["seed"])
    stored = doc["outcomes"]["base"]["panel0"]
    same = [a == b for name in stored for a, b in zip(fresh[name], stored[name][:k], strict=True)]
    assert np.mean(same) >= 0.95, (fresh, {n: s[:k] for n, s in stored.items()})
    p = np.array([j.p_yes for j in judgments(doc, "base")])
    assert p.min() <= 0.1 and p.max() >= 0.8 and 0.2 < np.median(p) < 0.8, p  # spread: friction matters


def test_friction_recovered_from_the_validators_judgments(panel):
    (lo, l_lo), (hi, l_hi) = (fit_friction(panel, "base", s) for s in (0.6, 1.6))
    assert l_lo[-1] < l_lo[0] and l_hi[-1] < l_hi[0]
    # from either side, at the truth within 5 % (module docstring: a shallow second minimum at 1.035)
    assert abs(lo - 1.0) <= 0.05 and abs(hi - 1.0) <= 0.05, \
        f"base world: friction_scale {lo:.3f} / {hi:.3f}, truth 1"


def test_a_more_slippery_world_reads_as_more_slippery(panel):
    base, _ = fit_friction(panel, "base", 1.0)
    for start in (0.6, 1.6):
        slip, losses = fit_friction(panel, "slippery", start)
        assert losses[-1] < losses[0]
        assert slip < 0.9 * base, (start, slip, base)


def test_a_30_percent_more_slippery_world_is_found_30_percent_more_slippery(panel):
    base, _ = fit_friction(panel, "base", 1.0)
    slip, _ = fit_friction(panel, "slippery", 1.0)
    ratio = slip / base
    assert abs(ratio - make_panel.WORLDS["slippery"]) <= 0.1 * make_panel.WORLDS["slippery"], \
        f"slippery / base = {slip:.3f} / {base:.3f} = {ratio:.3f}, truth 0.7"


def test_fit_cli_on_the_validators_judgments(panel, tmp_path):
    """``fallrisk fit`` on the same judgments as a CSV finds the value the Python fit finds, exit 0."""
    doc, _, _, _ = panel
    sd = tmp_path / "scenes"
    sd.mkdir()
    for i in range(make_panel.N_ROOMS):
        (sd / f"panel{i}.json").write_text(json.dumps(make_panel.room(i)))
    rows = ["scene,object,p_yes,n_raters"] + [f"{j.scene},{j.object},{j.p_yes:.6g},{j.n_raters}"
                                             for j in judgments(doc, "base")]
    (tmp_path / "j.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "fast.toml").write_text(FAST_TOML)
    out = tmp_path / "o" / "params.json"
    rc = fit_main([str(tmp_path / "j.csv"), "--scenes", str(sd), "--out", str(out), "--config",
                   str(tmp_path / "fast.toml"), "--fit", "friction_scale",
                   "--field", "wind", "--steps", "40", "--tol", "1e-7"])
    assert rc == 0
    got = json.loads(out.read_text())["params"]["friction_scale"]
    want, _ = fit_friction(panel, "base", 1.0)
    assert got == pytest.approx(want, rel=0.02)

"""Issue 2 acceptance: the model's p_fall against the MuJoCo Monte-Carlo truth of ../shared/data/oracle_dev.

Per field over all 64 dev objects: Spearman (average ranks) with the simulated P(fall), and ROC AUC for the
labels P(fall) >= 0.2 and P(fall) > 0.  Targets (earthquake 0.5 g and wind 12 m/s): AUC >= 0.95 and >= 0.90,
Spearman >= 0.75.  Nothing here is fitted to the data: defaults are physics (friction 0.6, 700 kg/m^3).
"""
import json

import numpy as np
import pytest

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params
from fallrisk_jax.engine.pipeline import score_batch, stack_scenes
from fallrisk_jax.fitting import metrics
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import load_scene_json

from .conftest import need_shared

CASES = {  # truth field -> (model field, physical params)
    "earthquake_0.5g": ("earthquake", {"pga_g": 0.5}),
    "wind_12": ("wind", {"wind_speed_ms": 12.0}),
    "earthquake_0.7g": ("earthquake", {"pga_g": 0.7}),
}
TARGETS = {"earthquake_0.5g": (0.75, 0.95, 0.90), "wind_12": (0.75, 0.95, 0.90)}


@pytest.fixture(scope="module")
def dev():
    root = need_shared("oracle_dev")
    cfg = load_config()
    files = sorted((root / "scenes").glob("scene_*.json"))
    specs = [load_scene_json(f) for f in files]
    truth = [json.loads((root / "truth" / f.name).read_text())["fields"] for f in files]
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = stack_scenes([build_scene(s, cfg, shapes) for s in specs])
    return cfg, specs, truth, scenes


def numbers(dev, truth_field):
    cfg, specs, truth, scenes = dev
    field, phys = CASES[truth_field]
    params = from_physical(phys, base=init_params(cfg))
    out = score_batch(scenes, params, cfg, (field,))[field]
    ours, sim = [], []
    for b, (spec, t) in enumerate(zip(specs, truth, strict=True)):
        for i, o in enumerate(spec.objects):
            ours.append(float(out.p_fall[b, i]))
            sim.append(t[truth_field][o.name]["p_fall"])
    ours, sim = np.array(ours), np.array(sim)
    return {"n": len(ours), "spearman": metrics.spearman(ours, sim), "auc_0.2": metrics.auc(sim >= 0.2, ours),
            "auc_0": metrics.auc(sim > 0, ours)}


@pytest.mark.parametrize("truth_field", sorted(CASES))
def test_dev_oracle_agreement(dev, truth_field):
    r = numbers(dev, truth_field)
    print(f"\n{truth_field}: {json.dumps({k: round(v, 4) for k, v in r.items()})}")
    assert r["n"] == 64
    if truth_field in TARGETS:
        s, a2, a0 = TARGETS[truth_field]
        assert r["spearman"] >= s and r["auc_0.2"] >= a2 and r["auc_0"] >= a0, r
    else:  # 0.7 g: no target, but the model must rank far better than chance
        assert r["spearman"] > 0.6 and r["auc_0.2"] > 0.85, r

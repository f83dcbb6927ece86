"""Physion push field: physical monotonicity and a small held-out run of physion_main."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax import calibrate
from fallrisk_jax.params import from_physical, init_params

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human" / "physion_towers"
pytestmark = pytest.mark.skipif(not (DATA / "human_by_stim.csv").exists(),
                                reason="needs ../shared/data/human/physion_towers (shared data not present)")


@pytest.fixture(scope="module")
def small():
    from fallrisk_jax.physion import load_physion
    from fallrisk_jax.physion_fit import build_batch, physion_config
    stims = load_physion(DATA)[:12]
    cfg = physion_config()
    return stims, cfg, build_batch(stims, cfg)


def test_push_harder_topples_more(small):
    stims, cfg, scenes = small
    p = []
    for ms in (0.3, 1.0, 3.0):
        prm = from_physical({"motion_scale": ms}, base=init_params(cfg))
        pk = np.asarray(calibrate.model_p_jit(prm, scenes, cfg, ("push",)))
        p.append(1 - np.prod(1 - pk, axis=1))
    p = np.array(p)
    assert np.all(p[1] >= p[0] - 1e-6) and np.all(p[2] >= p[1] - 1e-6)
    assert p[2].mean() > p[0].mean() + 0.1
    assert np.all((p >= 0) & (p <= 1))


def test_physion_main_small(tmp_path):
    from fallrisk_jax.physion_fit import physion_main
    rc = physion_main([str(DATA), "--folds", "2", "--limit", "12", "--steps", "3", "--method", "adam",
                       "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "predictions.csv").open()))
    assert len(rows) == 12 and {r["fold"] for r in rows} == {"0", "1"}
    assert all(0.0 <= float(r["p_model"]) <= 1.0 for r in rows)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["n_stimuli"] == 12 and -1 <= s["pearson_human"] <= 1
    assert 0.5 < s["accuracy_human"] <= 1.0
    for f in ("model_vs_human.png", "split_half.png"):
        assert (tmp_path / f).stat().st_size > 1000


def test_impact_speed_sliding_then_rolling():
    from fallrisk_jax.physion_fit import impact_speed
    g = 9.81
    assert impact_speed(4.0, 0.0, 1.0) == 4.0 and impact_speed(4.0, 0.3, 0.0) == 4.0
    # sliding phase: v^2 = v0^2 - 2 mu g d
    assert abs(impact_speed(4.0, 0.08, 0.5, g) - np.sqrt(16 - 2 * 0.08 * g * 0.5)) < 1e-9
    # past the rolling point (12 v0^2 / 49 mu g) it rolls on at 5/7 v0, continuously
    d_roll = 12 * 16 / (49 * 0.08 * g)
    assert abs(impact_speed(4.0, 0.08, 10 * d_roll, g) - 20 / 7) < 1e-9
    assert abs(impact_speed(4.0, 0.08, d_roll * (1 - 1e-9), g) - 20 / 7) < 1e-6
    assert impact_speed(4.0, 0.08, 0.3) > impact_speed(4.0, 0.08, 0.6) > impact_speed(2.0, 0.08, 0.6)


def test_push_info_from_data(small):
    from fallrisk_jax.physion_fit import approach_distance, push_info, rolling_mu
    stims, cfg, scenes = small
    for st in stims:
        pi = push_info(st, len(st.spec.objects))
        v0 = np.linalg.norm(st.push.force) / st.push.probe_mass
        k = int(np.argmax(np.asarray(pi.hit)))
        assert 5 / 7 * v0 - 1e-5 <= float(pi.speed) <= v0 + 1e-5
        assert 0.0 < approach_distance(st, k, np.asarray(pi.direction)) < 1.0  # the ball starts ~1 m out
        assert 0.0 < rolling_mu(st.push) < 1.0
        assert abs(float(pi.hit_z) - st.push.probe_pos[2]) < 1e-6  # blow at the ball's centre height
        assert 0.0 <= float(pi.restitution) <= 1.0

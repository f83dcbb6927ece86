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

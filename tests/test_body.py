import json
import sys
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.human import body

ROOT = Path(__file__).resolve().parents[1]
MOCAP = ROOT / ".." / "shared" / "data" / "mocap"


def test_defaults_are_normalised_and_plausible():
    m = body.default_body_model()
    for k in (m.hand, m.foot):
        np.testing.assert_allclose(float(k.speed_weights.sum()), 1.0, rtol=1e-5)
        np.testing.assert_allclose(float(k.swing_weights.sum()), 1.0, rtol=1e-5)
        assert float(k.height_lo) < float(k.height_hi)
        assert float(k.effective_mass) >= float(k.mass)
    assert 0.6 < float(m.hand.height_lo) < float(m.hand.height_hi) < 1.0       # table heights
    assert float(m.foot.height_hi) < 0.2
    assert 1.1 < float(m.walking_speed) < 1.6
    # de Leva fractions x mean adult mass (88.8 kg men, 76.4 kg women)
    np.testing.assert_allclose(float(m.hand.mass), (0.0061 * 88.8 + 0.0056 * 76.4) / 2, rtol=1e-6)
    np.testing.assert_allclose(float(m.foot.mass), (0.0137 * 88.8 + 0.0129 * 76.4) / 2, rtol=1e-6)
    assert float(m.hand.swing_weights[0]) > 0.5                                 # swing mostly along walking


@pytest.mark.skipif(not MOCAP.is_dir(), reason="shared mocap data (../shared/data/mocap) not present")
def test_committed_defaults_match_rederivation(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    import derive_body_defaults as d

    committed = json.loads((ROOT / "fallrisk_jax" / "data" / "body_defaults.json").read_text())
    dst = tmp_path / "fallrisk_jax" / "data"
    dst.mkdir(parents=True)
    monkeypatch.setattr(d, "ROOT", tmp_path)
    d.main(["x", str(MOCAP)])
    fresh = json.loads((dst / "body_defaults.json").read_text())
    for part in ("hand", "foot"):
        for k in ("height_band", "speed_weights", "swing_weights", "lateral_offset", "mass"):
            np.testing.assert_allclose(fresh[part][k], committed[part][k], rtol=1e-6, atol=1e-9)
    assert fresh["walking_speed"] == pytest.approx(committed["walking_speed"])

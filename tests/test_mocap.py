import warnings
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.human import mocap as M

MOCAP = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mocap"
needs_data = pytest.mark.skipif(not MOCAP.is_dir(),
                                reason="shared mocap data (../shared/data/mocap) not present")


def _write_trc(path, pos_mm, names, rate=100.0, units="mm"):
    F, Mk, _ = pos_mm.shape
    lines = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate}\t{rate}\t{F}\t{Mk}\t{units}\t{rate}\t1\t{F}",
             "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in names),
             "\t\t" + "\t".join(f"X{i+1}\tY{i+1}\tZ{i+1}" for i in range(Mk)), ""]
    for f in range(F):
        vals = ["" if np.isnan(v) else f"{v:.5f}" for v in pos_mm[f].ravel()]
        lines.append(f"{f+1}\t{f/rate:.3f}\t" + "\t".join(vals))
    path.write_text("\n".join(lines) + "\n")


def _synthetic(F=300, rate=100.0, v=1.2, amp=0.25, freq=0.9):
    t = np.arange(F) / rate
    x = v * t
    pel = np.stack([x, np.zeros(F), np.full(F, 0.95)], 1)
    hand = np.stack([x + amp * np.sin(2 * np.pi * freq * t), np.full(F, 0.2), np.full(F, 0.8)], 1)
    toe = np.stack([x, np.full(F, 0.1), np.full(F, 0.02) + 0.05 * (np.sin(2 * np.pi * freq * t) > 0)], 1)
    head = np.stack([x, np.zeros(F), np.full(F, 1.7)], 1)
    return np.stack([pel, hand, toe, head], 1), ["V.Sacral", "R.Wrist", "R.Toe", "Head"], t


def test_trc_units_gaps_and_derived_speeds(tmp_path):
    pos, names, t = _synthetic()
    mm = pos * 1000.0
    mm[50:60, 1] = np.nan                                   # a gap in the wrist
    _write_trc(tmp_path / "a.trc", mm, names)
    with pytest.warns(UserWarning, match="interpolated"):
        tr = M.load_trial(tmp_path / "a.trc")
    assert tr.positions.shape == (300, 4, 3) and tr.rate_hz == 100.0
    np.testing.assert_allclose(tr.positions[:, 0], pos[:, 0], atol=1e-6)
    # linear fill of a smooth path
    np.testing.assert_allclose(tr.positions[50:60, 1], pos[50:60, 1], atol=2e-3)
    st = M.derive_body_model(tr)
    assert abs(st.walking_speed - 1.2) < 1e-3
    # hand: forward speed v + amp*2*pi*f*cos(.) -> peak v + 2*pi*f*amp (smoothing lowers it a little)
    peak = 1.2 + 2 * np.pi * 0.9 * 0.25
    assert 0.9 * peak < st.hand.peak_speed <= peak + 1e-6
    assert abs(st.hand.lateral_offset - 0.2) < 1e-6
    assert abs(st.hand.height_band[1] - (0.8 - 0.02)) < 1e-6     # above the feet's contact level
    np.testing.assert_allclose(st.hand.speed_weights.sum(), 1.0)
    assert st.hand.swing_weights[0] > 0.9                     # moving forward, never backward (v > amp w)


def test_unknown_units_and_missing_markers_raise(tmp_path):
    pos, names, _ = _synthetic()
    _write_trc(tmp_path / "b.trc", pos * 1000, names, units="furlong")
    with pytest.raises(InputError, match="unknown units"):
        M.load_trial(tmp_path / "b.trc")
    np.savez(tmp_path / "c.npz", positions=pos * 37.0, names=np.array(names), t=np.arange(300) / 100.0)
    with pytest.raises(InputError, match="units"):
        M.load_npz(tmp_path / "c.npz", units=None)
    tr = M.MocapTrial(pos[:, [0, 3]], ("V.Sacral", "Head"), 100.0)
    with pytest.raises(InputError, match="no (hand|foot) markers"):
        M.derive_body_model(tr)
    with pytest.raises(InputError, match="unsupported"):
        (tmp_path / "d.xyz").write_text("x")
        M.load_trial(tmp_path / "d.xyz")
    assert issubclass(InputError, ValueError)


def test_y_up_npz_and_unit_detection(tmp_path):
    pos, names, t = _synthetic()
    yup = np.stack([pos[..., 0], pos[..., 2], -pos[..., 1]], -1)       # z-up -> y-up
    np.savez(tmp_path / "e.npz", positions=yup * 100.0, names=np.array(names), t=t, up_axis="y")
    tr = M.load_npz(tmp_path / "e.npz", units=None)                    # cm detected from body size
    np.testing.assert_allclose(tr.positions, pos, atol=1e-6)


@needs_data
@pytest.mark.parametrize("name,speed", [("btk_gait_walk_100hz_mm.trc", 1.44),
                                        ("btk_pig_flatfoot_walk_100hz_mm.c3d", 1.16),
                                        ("cmu_07_01_walk_joints_metres.npz", 1.36),
                                        ("cmu_08_02_walk_joints_metres.npz", 1.54)])
def test_real_trials(name, speed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tr = M.load_trial(MOCAP / name)
    z = tr.positions[..., 2]
    assert 1.3 < np.percentile(z.max(1), 50) < 2.0 and z.min() > -0.1     # metres, z up
    st = M.derive_body_model(tr)
    assert abs(st.walking_speed - speed) < 0.1                     # the values measured in the notes
    assert 0.6 < st.hand.height_band[1] < 1.0 and st.foot.height_band[1] < 0.2
    assert 2.0 < st.hand.peak_speed < 3.6 and 3.5 < st.foot.peak_speed < 5.5


@needs_data
def test_bvh_forward_kinematics_keeps_bone_lengths():
    tr = M.load_bvh(MOCAP / "cmu_131_01_start_walk_stop_metres.bvh")
    n = {k: i for i, k in enumerate(tr.names)}
    knee, ankle = tr.positions[:, n["LeftKnee"]], tr.positions[:, n["LeftAnkle"]]
    L = np.linalg.norm(knee - ankle, axis=1)
    np.testing.assert_allclose(L, np.hypot(0.133642, 0.367180), rtol=1e-6)   # |OFFSET| of LeftAnkle
    assert tr.rate_hz == pytest.approx(120.0, rel=1e-3)


@needs_data
def test_mocap_main(capsys):
    assert M.mocap_main([str(MOCAP / "cmu_07_01_walk_joints_metres.npz")]) == 0
    assert "walking speed" in capsys.readouterr().out
    assert M.mocap_main([str(MOCAP / "nope.trc")]) == 2
    assert "error:" in capsys.readouterr().err

"""Perception: synthetic scenes with known answers, bad inputs, the real scans and the dev benchmark."""
import sys
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.io import PointCloud, load_input
from fallrisk_jax.perception import perceive

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SCANS = DATA / "scans"
needs_scans = pytest.mark.skipif(not SCANS.exists(), reason="needs ../shared/data/scans (shared data not present)")
needs_dev = pytest.mark.skipif(not (DATA / "oracle_dev" / "scans").exists(),
                               reason="needs ../shared/data/oracle_dev/scans (shared data not present)")


def _plane(x0, x1, y0, y1, z, step=0.01):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def _box_surface(c, s, step=0.006):
    pts = []
    for ax in range(3):
        for sgn in (-1, 1):
            o = [a for a in range(3) if a != ax]
            u, v = np.meshgrid(np.arange(-s[o[0]] / 2, s[o[0]] / 2, step), np.arange(-s[o[1]] / 2, s[o[1]] / 2, step))
            p = np.zeros((u.size, 3))
            p[:, o[0]], p[:, o[1]], p[:, ax] = u.ravel(), v.ravel(), sgn * s[ax] / 2
            pts.append(p + np.asarray(c))
    return np.concatenate(pts)


def _synthetic():
    """Floor 4x4 m, a 1.2x0.8 m table top at 0.72 m with legs, two boxes on it and one on the floor."""
    floor = _plane(-2, 2, -2, 2, 0.0)
    top = _plane(-0.6, 0.6, -0.4, 0.4, 0.72)
    legs = [_box_surface((sx * 0.55, sy * 0.35, 0.35), (0.04, 0.04, 0.7)) for sx in (-1, 1) for sy in (-1, 1)]
    boxes = {"a": ((0.2, 0.1, 0.72 + 0.1), (0.1, 0.1, 0.2)), "b": ((-0.3, -0.1, 0.72 + 0.04), (0.16, 0.12, 0.08)),
             "c": ((1.2, 1.0, 0.15), (0.2, 0.2, 0.3))}
    objs = [_box_surface(c, s) for c, s in boxes.values()]
    # keep only what lies above the surface it rests on (the bottom face is not seen)
    objs = [o[o[:, 2] > c[2] - s[2] / 2 + 1e-3] for o, (c, s) in zip(objs, boxes.values())]
    return np.concatenate([floor, top] + legs + objs), boxes


@pytest.fixture(scope="module")
def synthetic():
    pts, boxes = _synthetic()
    return pts, boxes, perceive(PointCloud(pts, frame_hint="z_up"))


def test_synthetic_z_up(synthetic):
    pts, boxes, (spec, seg) = synthetic
    heights = [s["height_above_floor"] for s in spec.info["supports"]]
    assert any(abs(h - 0.72) < 0.01 for h in heights), heights
    assert spec.info["floor"]["visible"]
    np.testing.assert_allclose(spec.info["up"], [0, 0, 1], atol=0.01)
    assert len(spec.objects) == 3
    coms = np.array([spec.to_input(np.array(o.com))[0] for o in spec.objects])
    for c, s in boxes.values():
        d = np.linalg.norm(coms - np.array(c), axis=1).min()
        assert d < 0.02, (c, d)
    vols = sorted(o.volume for o in spec.objects)
    np.testing.assert_allclose(vols, sorted(np.prod(s) for _, s in boxes.values()), rtol=0.35)
    sup = {o.support for o in spec.objects}
    assert "floor" in sup and any(s.startswith("support_") for s in sup)
    for s in spec.surfaces:
        assert len(s.polygon) <= 16
    assert seg.labels.shape == (len(pts),)


def test_synthetic_camera_frame_pitched_and_in_mm():
    pts, boxes = _synthetic()
    # a camera 1.5 m up, pitched 35 deg down: x right, y down, z forward; and in millimetres
    a = np.radians(35.0)
    world_to_cam = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # z up -> y down, y fwd -> z fwd
    pitch = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    cam = ((pts - np.array([0, -2.5, 1.5])) @ world_to_cam.T) @ pitch.T
    spec, seg = perceive(PointCloud(cam * 1000.0, frame_hint="camera"))
    assert spec.info["units"] == "mm" and any("millimetres" in w for w in spec.info["warnings"])
    heights = [s["height_above_floor"] for s in spec.info["supports"]]
    assert any(abs(h - 0.72) < 0.015 for h in heights), heights
    assert len(spec.objects) == 3
    up_true = pitch @ world_to_cam @ np.array([0, 0, 1.0])
    assert np.dot(spec.info["up"], up_true) > np.cos(np.radians(2))
    # engine -> input: the floor point maps onto the input's floor plane (mm)
    f = spec.to_input(np.array([0.3, 0.2, 0.0]))[0] / 1000.0
    floor_in = ((np.array([[0, 0, 0.0]]) - np.array([0, -2.5, 1.5])) @ world_to_cam.T @ pitch.T)[0]
    assert abs(np.dot(f - floor_in, up_true)) < 0.01


def test_bad_inputs():
    with pytest.raises(InputError, match="empty"):
        perceive(PointCloud(np.zeros((0, 3))))
    with pytest.raises(InputError, match="NaN"):
        perceive(PointCloud(np.full((50, 3), np.nan)))
    wall = _plane(-2, 2, -1, 1, 0.0)[:, [0, 2, 1]]  # a vertical plane only (z up frame)
    with pytest.raises(InputError, match="horizontal"):
        perceive(PointCloud(wall, frame_hint="z_up"))
    with pytest.raises(InputError, match="kilometres"):
        perceive(PointCloud(_synthetic()[0] / 1000.0, frame_hint="z_up"))


def test_single_plane_is_an_input_error():
    with pytest.raises(InputError, match="single flat plane"):
        perceive(PointCloud(_plane(-2, 2, -2, 2, 0.3), frame_hint="z_up"))


@pytest.fixture(scope="module")
def real():
    out = {}
    for p in sorted(SCANS.iterdir()) if SCANS.exists() else []:
        out[p.name] = perceive(load_input(p))
    return out


@needs_scans
def test_every_real_scan_runs_end_to_end(real):
    assert len(real) == 6
    for name, (spec, seg) in real.items():
        assert spec.info["floor"]["plane"] and len(spec.info["up"]) == 3, name
        for o in spec.objects:
            assert o.volume > 0 and np.isfinite(o.com).all(), name
            assert o.support == "floor" or any(s.id == o.support for s in spec.surfaces), name


@needs_scans
def test_tum_desk(real):
    spec, _ = real["tum_desk"]
    assert spec.info["floor"]["visible"]
    desk = [s for s in spec.info["supports"] if 0.70 <= s["height_above_floor"] <= 0.76 and s["area_m2"] > 0.3]
    assert desk, spec.info["supports"]
    raised = {s["id"] for s in spec.info["supports"] if s["height_above_floor"] >= 0.70}
    on = [o for o in spec.objects if o.support in raised]
    assert len(on) >= 8, len(on)


@needs_scans
def test_pcl_lms400_table(real):
    spec, _ = real["pcl_table_scene_lms400_1cm.pcd"]
    tables = [s for s in spec.info["supports"] if abs(s["height_above_floor"] - 0.68) < 0.04]
    assert tables, spec.info["supports"]
    assert any(o.support == tables[0]["id"] for o in spec.objects)


@needs_dev
@pytest.mark.xfail(strict=True, reason="issue 4 acceptance not met yet: dev recall 0.66, precision 0.59, median COM err 2.4 cm")
def test_dev_benchmark():
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_segmentation import evaluate

    rows = [evaluate(f"scene_0{i}", score=False) for i in range(6)]
    g = sum(r["gt"] for r in rows)
    m = sum(r["matched"] for r in rows)
    p = sum(r["pred"] for r in rows)
    errs = [e for r in rows for e in r["com_errs"]]
    assert m / g >= 0.9 and m / p >= 0.9 and np.median(errs) <= 0.02

import json
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.io import PointCloud, load_input, to_metres

SCANS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans"


def _box_points(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-1, -1, 0], [1, 1, 1], size=(n, 3))


def _write_ply(path, pts, cols=None, comment="z up, metres"):
    head = ["ply", "format ascii 1.0", f"comment {comment}", f"element vertex {len(pts)}",
            "property float x", "property float y", "property float z"]
    if cols is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head.append("end_header")
    rows = [" ".join(f"{v:.6f}" for v in p)
            + ("" if cols is None else " " + " ".join(str(int(c)) for c in cols[i]))
            for i, p in enumerate(pts)]
    path.write_text("\n".join(head + rows) + "\n")


def test_ply_with_colour(tmp_path):
    pts = _box_points(500)
    cols = np.tile([[255, 0, 0]], (500, 1))
    _write_ply(tmp_path / "a.ply", pts, cols)
    c = load_input(tmp_path / "a.ply")
    assert isinstance(c, PointCloud) and c.points.shape == (500, 3) and c.frame_hint == "z_up"
    np.testing.assert_allclose(c.points, pts, atol=1e-5)
    np.testing.assert_allclose(c.colors[:, 0], 1.0)


def test_text_npy_pcd_with_nan(tmp_path):
    pts = _box_points(400)
    np.savetxt(tmp_path / "a.xyz", pts)
    (tmp_path / "b.pts").write_text(f"{len(pts)}\n" + "\n".join(" ".join(map(str, p)) for p in pts))
    np.save(tmp_path / "c.npy", pts.reshape(20, 20, 3))
    organized = pts.copy()
    organized[::4] = np.nan
    hdr = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 20\n"
           "HEIGHT 20\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 400\nDATA ascii\n")
    (tmp_path / "d.pcd").write_text(hdr + "\n".join(" ".join("nan" if not np.isfinite(v) else f"{v:.6f}"
                                                             for v in p) for p in organized) + "\n")
    for name, n in (("a.xyz", 400), ("b.pts", 400), ("c.npy", 400), ("d.pcd", 300)):
        c = load_input(tmp_path / name)
        assert len(c.points) == n, name
        assert np.isfinite(c.points).all()
    assert load_input(tmp_path / "c.npy").frame_hint == "camera"
    assert load_input(tmp_path / "d.pcd").frame_hint == "camera"


def test_meshes_are_sampled(tmp_path):
    import trimesh

    m = trimesh.creation.box(extents=(1.0, 0.5, 0.2))
    for ext in ("obj", "stl", "glb", "ply"):
        m.export(tmp_path / f"m.{ext}")
        c = load_input(tmp_path / f"m.{ext}")
        assert c.kind == "mesh" and len(c.points) >= 20000, ext
        ext_ = np.ptp(c.points, axis=0)
        np.testing.assert_allclose(np.sort(ext_), [0.2, 0.5, 1.0], atol=1e-3)


def test_scene_json_goes_to_spec(tmp_path):
    d = {"furniture": [{"name": "t", "type": "table", "pos": [0, 0], "size": [1, 1]}],
         "objects": [{"name": "c", "shape": "box", "size": [0.1, 0.1, 0.1], "support": "t"}]}
    (tmp_path / "s.json").write_text(json.dumps(d))
    s = load_input(tmp_path / "s.json")
    assert s.objects[0].name == "c"


@pytest.mark.parametrize("content, what", [
    (b"", "empty"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n", "x y z"),
    (b"garbage header\n", "PLY"),
])
def test_bad_files_give_one_line_errors(tmp_path, content, what):
    p = tmp_path / "bad.ply"
    p.write_bytes(content)
    with pytest.raises(InputError, match=what) as e:
        load_input(p)
    assert "\n" not in str(e.value)


def test_corrupt_pcd_and_all_nan_and_faceless_mesh(tmp_path):
    (tmp_path / "a.pcd").write_text("VERSION 0.7\nFIELDS a b\nDATA ascii\n1 2\n")
    with pytest.raises(InputError, match="x y z"):
        load_input(tmp_path / "a.pcd")
    np.save(tmp_path / "n.npy", np.full((100, 3), np.nan))
    with pytest.raises(InputError, match="NaN"):
        load_input(tmp_path / "n.npy")
    (tmp_path / "v.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(InputError, match="no faces"):
        load_input(tmp_path / "v.obj")
    with pytest.raises(InputError, match="no such file"):
        load_input(tmp_path / "missing.ply")


def test_units_mm_fixed_km_refused():
    pts = _box_points(2000) * np.array([4.0, 3.0, 2.5])
    mm = to_metres(PointCloud(pts * 1000.0))
    assert mm.scale == 0.001 and mm.units == "mm" and mm.warnings
    assert to_metres(PointCloud(pts)).scale == 1.0
    with pytest.raises(InputError, match="kilometres"):
        to_metres(PointCloud(pts / 1000.0))


@pytest.mark.skipif(not SCANS.exists(), reason="needs ../shared/data/scans (shared data not present)")
def test_real_scans_load_with_colour():
    c = load_input(SCANS / "tum_desk")
    assert c.kind == "rgbd" and c.colors is not None and len(c.points) > 200000
    p = load_input(SCANS / "pcl_table_scene_mug_stereo.pcd")
    assert p.colors is not None and np.isfinite(p.points).all() and len(p.points) < 307200  # NaNs dropped


def test_ascii_ply_and_pcd_with_nan_inf_and_packed_colour_are_parsed_exactly(tmp_path):
    """ASCII bodies are parsed by the package, not Open3D: its PLY reader (RPly) stops at ``inf`` and returns
    the rows before it padded with stale memory (seen: one point of 6.9e-310 from a 3-row file), and its PCD
    reader reads a word as 0. NaN/inf rows are dropped; the rest are the file's numbers, with their colours
    (PLY uchar; PCD's packed rgb float: the float's bits are 0x00RRGGBB)."""
    pts = _box_points(60, seed=3)
    cols = np.random.default_rng(4).integers(0, 256, (60, 3))
    bad = [5, 17, 40]
    rows = []
    for i, (p, c) in enumerate(zip(pts, cols, strict=True)):
        real = " ".join(f"{v:.6f}" for v in p)
        xyz = ("nan", "1.0", "inf")[bad.index(i)] + " 0.5 0.5" if i in bad else real
        rows.append(f"{xyz} {c[0]} {c[1]} {c[2]}")
    head = ["ply", "format ascii 1.0", "element vertex 60", "property float x", "property float y",
            "property float z", "property uchar red", "property uchar green", "property uchar blue",
            "end_header"]
    (tmp_path / "a.ply").write_text("\n".join(head + rows) + "\n")
    keep = np.setdiff1d(np.arange(60), [5, 40])  # row 17 ("1.0 0.5 0.5") is finite
    want_pts = pts.copy()
    want_pts[17] = [1.0, 0.5, 0.5]
    c = load_input(tmp_path / "a.ply")
    np.testing.assert_allclose(c.points, want_pts[keep], atol=1e-6)
    np.testing.assert_allclose(c.colors, cols[keep] / 255.0)

    packed = (cols[:, 0] << 16 | cols[:, 1] << 8 | cols[:, 2]).astype(np.uint32).view(np.float32)
    body = [("nan nan nan nan" if i in bad else " ".join(f"{v:.6f}" for v in p) + f" {packed[i]:.9g}")
            for i, p in enumerate(pts)]
    hdr = ("VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 60\nHEIGHT 1\n"
           "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 60\nDATA ascii\n")
    (tmp_path / "b.pcd").write_text(hdr + "\n".join(body) + "\n")
    keep = np.setdiff1d(np.arange(60), bad)
    c = load_input(tmp_path / "b.pcd")
    np.testing.assert_allclose(c.points, pts[keep], atol=1e-6)
    np.testing.assert_allclose(c.colors, cols[keep] / 255.0)


PLY2 = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"


@pytest.mark.parametrize("name,text,word", [
    ("w.ply", PLY2 + "end_header\n1 2 3\n1 x 3\n", "'x'"),
    ("w.pcd", "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 2\nDATA ascii\n"
              "1 2 3\n1 2 3e\n", "'3e'"),
    ("s.ply", PLY2 + "end_header\n1 2 3\n1 2\n7\n", "2 points of 3 values"),
])
def test_ascii_bodies_with_words_or_short_rows_are_corrupt(tmp_path, name, text, word):
    (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match="corrupt") as e:
        load_input(tmp_path / name)
    assert word in str(e.value) and "re-export" in str(e.value)

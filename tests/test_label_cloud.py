"""The labelled point cloud (PLY with a ``label`` property) written beside the risk-coloured one: read back by
Open3D's tensor reader (an independent PLY parser), it holds the scan's valid points, colours and the
segmentation's labels, and the header names every object."""
import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.io import PointCloud, load_input
from fallrisk_jax.report.scanviz import write_label_cloud
from tests.test_perception import _synthetic


@pytest.fixture(scope="module")
def scan():
    pts, boxes = _synthetic()
    rng = np.random.default_rng(0)
    pts = pts + rng.normal(0, 1e-4, pts.shape)
    pts[::997] = np.nan  # invalid depth: dropped from the labelled cloud
    cols = rng.uniform(0, 1, pts.shape)
    cloud = PointCloud(pts, cols, frame_hint="z_up")
    spec, seg = perceive(cloud)
    return cloud, spec, seg, boxes


def _read(path):
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(path))
    return (pc.point.positions.numpy().astype(float), pc.point.label.numpy().ravel(),
            pc.point.colors.numpy() if "colors" in pc.point else None)


def test_label_cloud_round_trips_points_colours_and_labels(scan, tmp_path):
    cloud, spec, seg, boxes = scan
    path = write_label_cloud(tmp_path / "label_cloud.ply", cloud, seg)
    xyz, lab, col = _read(path)
    ok = np.isfinite(cloud.points).all(axis=1)
    assert len(xyz) == ok.sum() < len(cloud.points)
    np.testing.assert_array_equal(xyz, cloud.points[ok])  # doubles: bit-exact
    np.testing.assert_array_equal(lab, seg.labels[ok])
    assert col is not None
    np.testing.assert_allclose(np.asarray(col, float) / (255.0 if col.dtype == np.uint8 else 1.0),
                               cloud.colors[ok], atol=0.5 / 255 + 1e-6)
    head = path.read_bytes()[:4096].decode("ascii", "replace")
    for k, name in enumerate(seg.names):
        assert f"comment label {k} {name}\n" in head
    # the labels say where the objects are: each box's points carry one object label, the floor's -2
    for c, s in boxes.values():
        inside = np.all(np.abs(xyz - np.asarray(c)) < np.asarray(s) / 2 - 0.01, axis=1) | \
            (np.all(np.abs(xyz[:, :2] - np.asarray(c)[:2]) < np.asarray(s)[:2] / 2 - 0.01, axis=1)
             & (np.abs(xyz[:, 2] - (c[2] + s[2] / 2)) < 1e-3))  # the top face
        vals, n = np.unique(lab[inside], return_counts=True)
        assert vals[np.argmax(n)] >= 0 and n.max() >= 0.9 * inside.sum(), (c, vals, n)
    far_floor = (np.abs(xyz[:, 2]) < 1e-3) & (np.abs(xyz[:, 0]) > 1.6)
    assert far_floor.sum() > 100 and (lab[far_floor] == -2).mean() > 0.95
    # and the file is a scan the reader takes as input again
    back = load_input(path)
    np.testing.assert_array_equal(back.points, cloud.points[ok])


def test_label_cloud_refuses_a_mismatched_cloud_and_other_suffixes(scan, tmp_path):
    cloud, _, seg, _ = scan
    with pytest.raises(InputError, match="differ"):
        write_label_cloud(tmp_path / "x.ply", PointCloud(cloud.points[:-1]), seg)
    with pytest.raises(InputError, match=r"\.ply"):
        write_label_cloud(tmp_path / "x.pcd", cloud, seg)
    assert not list(tmp_path.iterdir())

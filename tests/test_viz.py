"""Figures: an absolute colour scale in J, axes cropped to the objects, few labels that never overlap."""
from __future__ import annotations

from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest
from matplotlib.text import Annotation

from fallrisk_jax.report import scanviz, viz
from fallrisk_jax.scene.spec import parse_scene
from tests.helpers import cup, scene_dict

matplotlib.use("Agg")


def _capture(monkeypatch) -> list:
    """Keep the figures the plot functions close, to inspect them."""
    figs: list = []
    monkeypatch.setattr(viz.plt, "close", figs.append)
    return figs


def _report(spec, fields: dict[str, list[float]], flagged: dict[str, list[bool]], flag=0.2) -> dict:
    objs = [{"id": o.name, "risk_J": {f: v[i] for f, v in fields.items()},
             "p_fall": {f: float(flagged[f][i]) for f in fields},
             "flagged": {f: flagged[f][i] for f in fields}} for i, o in enumerate(spec.objects)]
    return {"objects": objs, "config": {"risk": {"flag_p_fall": flag}}}


def _panels(fig) -> list:
    return [a for a in fig.axes if a.get_label() != "<colorbar>"]


def _annotations(ax) -> list:
    return [t for t in ax.texts if isinstance(t, Annotation)]


def _boxes(fig, texts) -> list:
    """Each label's box (its bbox patch, without the leader line), display px."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    return [t.get_bbox_patch().get_window_extent(r) for t in texts]


def test_colour_scale_is_absolute_log_joules():
    cm, lo, hi = viz.RISK_CMAP, np.log10(viz.RISK_VMIN_J), np.log10(viz.RISK_VMAX_J)
    under, over = np.array(cm.get_under()[:3]), np.array(cm.get_over()[:3])
    v = np.array([0.0, 4e-5, 2e-3, 10 ** -0.5, 30.0, 1e3])
    got = viz.risk_rgb(v)
    # independent: position on the log axis between 1 mJ and 100 J
    for k in (2, 3, 4):
        np.testing.assert_allclose(got[k], np.array(cm((np.log10(v[k]) - lo) / (hi - lo))[:3]), atol=1e-6)
    np.testing.assert_allclose(got[:2], [under, under])
    np.testing.assert_allclose(got[5], over)
    # a quake peaking at 4e-5 J no longer takes the top colour because it is the largest in its panel
    assert not np.allclose(viz.risk_rgb([4e-5])[0], viz.risk_rgb([50.0])[0])
    assert got[4][0] > 0.85 and got[4][1] < 0.35, "30 J is red"


def _spec(n=3, spread=0.5):
    xs = np.linspace(-spread, spread, n)
    return parse_scene(scene_dict([cup(f"c{i}", at=(float(x), 0.1 * (i % 3))) for i, x in enumerate(xs)]))


def test_top_view_quiet_panel_says_nothing_at_risk(monkeypatch, tmp_path):
    figs = _capture(monkeypatch)
    spec = _spec(3)
    rep = _report(spec, {"earthquake": [4e-5, 1e-6, 0.0], "wind": [5.0, 0.2, 0.0]},
                  {"earthquake": [False] * 3, "wind": [True, False, False]})
    out = viz.plot_top_view(tmp_path / "top.png", spec, rep, ["earthquake", "wind"])
    assert out.stat().st_size > 10_000
    fig = figs[0]
    quake, wind = _panels(fig)
    assert "nothing at risk" in quake.get_title() and "0.04 mJ" in quake.get_title()
    assert "1 flagged" in wind.get_title() and "nothing" not in wind.get_title()
    under = np.array(viz.RISK_CMAP.get_under()[:3])
    obj_patches = lambda ax: [p for p in ax.patches if p.get_zorder() >= 3]  # noqa: E731
    for p in obj_patches(quake):
        np.testing.assert_allclose(p.get_facecolor()[:3], under, atol=1e-6)
    assert _annotations(quake) == [], "nothing above 1 mJ: no labels"
    w = obj_patches(wind)
    np.testing.assert_allclose(w[0].get_edgecolor()[:3], matplotlib.colors.to_rgb("#c00000"))
    assert [a.get_text().split("\n")[0] for a in _annotations(wind)] == ["c0", "c1"]


def test_top_view_crops_and_labels_only_the_riskiest(monkeypatch, tmp_path):
    figs = _capture(monkeypatch)
    spec = _spec(20, spread=0.45)  # 20 cups crowded on one table
    vals = list(np.geomspace(50.0, 1e-2, 20))
    rep = _report(spec, {"wind": vals}, {"wind": [v > 1 for v in vals]})
    viz.plot_top_view(tmp_path / "top.png", spec, rep, ["wind"])
    fig = figs[0]
    (ax,) = _panels(fig)
    ann = _annotations(ax)
    assert [a.get_text().split("\n")[0] for a in ann] == [f"c{i}" for i in range(viz.N_LABELS)]
    boxes = _boxes(fig, ann)
    frame = ax.get_window_extent(fig.canvas.get_renderer())
    for i, a in enumerate(boxes):
        assert frame.x0 <= a.x0 and a.x1 <= frame.x1 and frame.y0 <= a.y0 and a.y1 <= frame.y1
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)
    # cropped to the table (1.2 x 0.8 m) and its cups, not to a room
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 <= -0.6 and x1 >= 0.6 and y0 <= -0.4 and y1 >= 0.4
    assert max(x1 - x0, y1 - y0) < 1.2 * 1.25 + 0.4


def test_place_labels_keep_apart_and_off_the_points():
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
    rng = np.random.default_rng(1)
    pts = rng.normal(0, 0.08, (10, 2))  # a tight cluster in a 4 m axis
    ax.set_xlim(-2, 2)
    ax.set_ylim(-2, 2)
    ann = viz.place_labels(ax, pts, [f"object_{k}\n{k} J" for k in range(10)], avoid=pts)
    boxes = _boxes(fig, ann)
    anchors = ax.transData.transform(pts)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b)
        assert not any(a.contains(*p) for p in anchors), "a label covers a point"
    plt.close(fig)


def _fake_scan(n_obj=12, wall_y=8.0):
    """A table scene and a duck-typed segmentation: points around each cup, floor, and a far wall."""
    spec = _spec(n_obj, spread=0.5)
    rng = np.random.default_rng(0)
    pts, labels = [], []
    for k, o in enumerate(spec.objects):
        pts.append(np.asarray(o.com) + rng.normal(0, 0.01, (50, 3)))
        labels += [k] * 50
    floor = np.c_[rng.uniform(-3, 3, (400, 2)), np.zeros(400)]
    wall = np.c_[rng.uniform(-3, 3, 200), np.full(200, wall_y), rng.uniform(0, 2.5, 200)]
    pts += [floor, wall]
    labels += [-2] * 400 + [-1] * 200
    pts = np.vstack(pts)
    seg = SimpleNamespace(labels=np.array(labels), names=[o.name for o in spec.objects], engine_points=pts)
    cloud = SimpleNamespace(points=pts, colors=None)
    return spec, cloud, seg


def test_scan_figure_crops_to_objects_and_labels_few(monkeypatch, tmp_path):
    figs = _capture(monkeypatch)
    spec, cloud, seg = _fake_scan()
    risks = {o.name: float(v) for o, v in zip(spec.objects, np.geomspace(80.0, 1e-4, 12), strict=True)}
    scanviz.plot_scan_risk(tmp_path / "scan.png", cloud, seg, spec, risks, field="wind", n_flagged=3)
    fig = figs[0]
    top, side = _panels(fig)
    assert top.get_ylim()[1] < 2.0, "the wall 8 m away is cropped off"
    assert side.get_ylim()[0] <= 0.0 <= side.get_ylim()[1]
    labels = [a.get_text() for a in _annotations(side)]
    assert 1 <= len(labels) <= scanviz.N_LABELS
    assert labels[0].startswith("c0 ") and labels[0].endswith(" J")
    assert all(risks[t.split()[0]] >= viz.RISK_VMIN_J for t in labels)
    title = fig._suptitle.get_text()
    assert "wind risk" in title and "3 flagged" in title
    # the points of a scored object carry its colour on the absolute scale
    np.testing.assert_allclose(scanviz.point_colors(cloud, seg, risks)[seg.labels == 0],
                               np.tile(viz.risk_rgb([80.0]), (50, 1)))


def test_scan_figure_quiet_scene(monkeypatch, tmp_path):
    figs = _capture(monkeypatch)
    spec, cloud, seg = _fake_scan(4)
    scanviz.plot_scan_risk(tmp_path / "scan.png", cloud, seg, spec, {o.name: 4e-5 for o in spec.objects})
    assert "nothing at risk" in figs[0]._suptitle.get_text()
    assert _annotations(_panels(figs[0])[1]) == []


@pytest.mark.parametrize("v,want", [(250.0, "250 J"), (7.84, "7.8 J"), (0.044, "0.044 J"),
                                    (4.2e-5, "0.042 mJ")])
def test_joule_labels(v, want):
    assert viz.fmt_j(v) == want

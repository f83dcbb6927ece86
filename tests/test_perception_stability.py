"""Stage 4c (perception.stability): segments grouped by whether they could stand alone, judged with the
engine's own geometry. Closed forms for the margin and the tipping rise, synthetic segments (a slab leaning on
a box, two touching boxes, two boxes clustering joined), and a rendered room of ../shared/data/oracle_dev2
against its per-point labels; an upward face inside a segment (stacked or side-by-side boxes, a pot's inside)
on synthetic boxes and on a real mOSD scan of stacked boxes against its per-point labels."""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.geom2d import rect_polygon
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.stability import (
    _Judge,
    footprint_margin,
    merge_unstable,
    split_implausible,
    split_nonconvex,
    stance,
    tip_height,
)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
DEV2 = DATA / "oracle_dev2"
OSD = DATA / "labelled" / "osd_learn"
CFG = PerceptionConfig()
STRICT = replace(CFG, stab_min_margin=0.01)  # the centre-of-mass test (the default)
LOOSE = replace(CFG, stab_min_margin=0.0)  # only the touch test: floating segments merge
RIGHT = np.array([[1.2, 0.06, 1.0]])  # a sensor up to the right of the synthetic segments
LEFT = np.array([[-1.2, 0.06, 1.0]])


def _box(x0, x1, y0, y1, z0, z1, step=0.008):
    """Points on the four sides and the top of an axis-aligned box (no bottom: it stands on z0)."""
    xs, ys, zs = (np.arange(a, b + 1e-9, step) for a, b in ((x0, x1), (y0, y1), (z0, z1)))
    out = []
    for x in (x0, x1):
        yy, zz = np.meshgrid(ys, zs)
        out.append(np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], 1))
    for y in (y0, y1):
        xx, zz = np.meshgrid(xs, zs)
        out.append(np.stack([xx.ravel(), np.full(xx.size, y), zz.ravel()], 1))
    xx, yy = np.meshgrid(xs, ys)
    out.append(np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z1)], 1))
    return np.unique(np.concatenate(out).round(6), axis=0)


def _slab(foot, top, y0, y1, step=0.008):
    """Points on a thin slab leaning from ``foot`` (x, z) to ``top`` (x, z), across y0..y1."""
    t = np.arange(0.0, 1.0 + 1e-9, step / math.dist(foot, top))
    ys = np.arange(y0, y1 + 1e-9, step)
    tt, yy = np.meshgrid(t, ys)
    x = foot[0] + tt * (top[0] - foot[0])
    z = foot[1] + tt * (top[1] - foot[1])
    return np.stack([x.ravel(), yy.ravel(), z.ravel()], 1)


def test_footprint_margin_is_the_distance_to_the_nearest_edge_and_zero_outside():
    sq = rect_polygon(0.0, 0.0, 0.2, 0.1, 0.0)  # 0.2 x 0.1 m
    for x, y in ((0.0, 0.0), (0.05, 0.01), (-0.08, -0.03)):
        # 16 directions include the axes: the exact distance to the nearest edge of a rectangle
        assert footprint_margin(sq, np.array([x, y]), 16) == pytest.approx(min(0.1 - abs(x), 0.05 - abs(y)),
                                                                           abs=1e-6)
    assert footprint_margin(sq, np.array([0.15, 0.0]), 16) == 0.0  # outside: it cannot stand
    turned = rect_polygon(0.3, -0.2, 0.2, 0.2, 0.4)
    assert footprint_margin(turned, np.array([0.3, -0.2]), 16) == pytest.approx(0.1, abs=1e-5)


def test_tip_height_is_the_rise_of_the_centre_of_mass_over_the_edge():
    for d, h in ((0.05, 0.1), (0.02, 0.3), (0.0, 0.2)):
        assert tip_height(d, h) == pytest.approx(math.hypot(d, h) - h, abs=1e-7)


def test_a_box_stands_and_a_slab_leaning_out_of_its_footprint_does_not():
    box = _box(0.0, 0.12, 0.0, 0.12, 0.0, 0.12)
    s = stance(box, 0.0, None, STRICT)
    assert s.stands(STRICT) and s.margin == pytest.approx(0.06, abs=0.012)  # centre of a 12 cm square
    slab = _slab((-0.1, 0.0), (-0.005, 0.12), 0.02, 0.1)
    t = stance(slab, 0.0, None, STRICT)
    assert t.contact >= CFG.stab_contact_points and not t.stands(STRICT) and t.margin == 0.0
    assert t.stands(LOOSE)  # the touch test alone only asks that it touch its support
    floating = box + np.array([0.0, 0.0, 0.2])  # touches nothing at the support's height
    assert stance(floating, 0.0, None, CFG).contact == 0 and not stance(floating, 0.0, None, CFG).stands(CFG)


def test_a_segment_that_cannot_stand_is_merged_into_the_neighbour_it_leans_on():
    box = _box(0.0, 0.12, 0.0, 0.12, 0.0, 0.12)
    slab = _slab((-0.1, 0.0), (-0.005, 0.12), 0.02, 0.1)
    p = np.concatenate([box, slab])
    a, b = np.arange(len(box)), np.arange(len(box), len(p))
    out = merge_unstable(p, [a, b], _Judge(p, 0.0, LEFT, None, STRICT), STRICT)
    assert len(out) == 1 and sorted(out[0].tolist()) == list(range(len(p)))
    # the touch test alone (stab_min_margin 0) keeps a segment that touches its support; without sensor
    # positions (a hidden contact cannot be told from a missing one) nothing merges
    assert len(merge_unstable(p, [a, b], _Judge(p, 0.0, LEFT, None, LOOSE), LOOSE)) == 2
    assert len(merge_unstable(p, [a, b], _Judge(p, 0.0, None, None, STRICT), STRICT)) == 2
    # the same slab with nothing to lean on stays what it is
    assert len(merge_unstable(slab, [np.arange(len(slab))], _Judge(slab, 0.0, LEFT, None, STRICT),
                              STRICT)) == 1


def test_a_piece_floating_over_the_support_merges_only_where_a_sensor_saw_the_support_under_it():
    box = _box(0.0, 0.12, 0.0, 0.12, 0.0, 0.15)
    cap = _box(0.125, 0.2, 0.02, 0.1, 0.08, 0.15)  # an overhang beside the box's top: not on its top
    p = np.concatenate([box, cap])
    segs = [np.arange(len(box)), np.arange(len(box), len(p))]
    assert not stance(cap, 0.0, None, CFG).stands(CFG)  # no contact with the support at all
    out = merge_unstable(p, segs, _Judge(p, 0.0, RIGHT, None, CFG), CFG)
    assert len(out) == 1
    # seen from the left the box hides the support under the cap: it may stand behind it, it stays
    assert len(merge_unstable(p, segs, _Judge(p, 0.0, LEFT, None, CFG), CFG)) == 2
    out = merge_unstable(p, segs, _Judge(p, 0.0, RIGHT, None, LOOSE), LOOSE)
    assert len(out) == 1
    off = replace(LOOSE, stab_contact_points=0)  # and stab_min_margin 0: no merging at all
    assert len(merge_unstable(p, segs, _Judge(p, 0.0, RIGHT, None, off), off)) == 2


def test_two_touching_boxes_that_each_stand_are_not_merged_and_a_stack_is_left_for_stacks():
    a_pts = _box(0.0, 0.12, 0.0, 0.12, 0.0, 0.15)
    b_pts = _box(0.125, 0.25, 0.0, 0.12, 0.0, 0.10)  # 5 mm apart: touching within stab_touch
    p = np.concatenate([a_pts, b_pts])
    segs = [np.arange(len(a_pts)), np.arange(len(a_pts), len(p))]
    assert len(merge_unstable(p, segs, _Judge(p, 0.0, RIGHT, None, STRICT), STRICT)) == 2
    top = _box(0.02, 0.10, 0.02, 0.10, 0.152, 0.22)  # on the first box's top: no contact with the support
    p2 = np.concatenate([a_pts, top])
    segs2 = [np.arange(len(a_pts)), np.arange(len(a_pts), len(p2))]
    assert len(merge_unstable(p2, segs2, _Judge(p2, 0.0, RIGHT, None, STRICT), STRICT)) == 2


def test_two_boxes_joined_at_a_neck_are_split_and_a_single_box_is_not():
    a_pts = _box(0.0, 0.15, 0.0, 0.15, 0.0, 0.12)
    b_pts = _box(0.15, 0.30, 0.10, 0.25, 0.0, 0.12)  # overlapping the first one's side by 5 cm: an L-ish pair
    p = np.unique(np.concatenate([a_pts, b_pts]).round(6), axis=0)
    seg = [np.arange(len(p))]
    out = split_implausible(p, seg, _Judge(p, 0.0, None, None, CFG), CFG)
    assert len(out) == 2
    cx = sorted(float(p[c, 0].mean()) for c in out)
    assert cx[0] < 0.15 < cx[1]
    single = _box(0.0, 0.3, 0.0, 0.15, 0.0, 0.12)
    assert len(split_implausible(single, [np.arange(len(single))],
                                 _Judge(single, 0.0, None, None, CFG), CFG)) == 1
    off = replace(CFG, stab_neck_share=0.0)
    assert len(split_implausible(p, seg, _Judge(p, 0.0, None, None, off), off)) == 1
    # the same outline as a thin thing (a magazine seen in two patches, under thin_height) stays one
    flat = np.unique(np.concatenate([_box(0.0, 0.15, 0.0, 0.15, 0.0, 0.01),
                                     _box(0.15, 0.30, 0.10, 0.25, 0.0, 0.01)]).round(6), axis=0)
    assert len(split_implausible(flat, [np.arange(len(flat))], _Judge(flat, 0.0, None, None, CFG), CFG)) == 1


def _hide_under(pts, x0, x1, y0, y1, z):
    """``pts`` without its points at height ``z`` inside [x0, x1] x [y0, y1] (a top face hidden by what stands
    on it)."""
    m = (np.abs(pts[:, 2] - z) < 1e-6) & (pts[:, 0] > x0) & (pts[:, 0] < x1) & (pts[:, 1] > y0) & \
        (pts[:, 1] < y1)
    return pts[~m]


def _labelled(*parts):
    """(points, [N] part index) of the union of point sets, duplicates (shared faces) dropped."""
    lab = np.concatenate([np.full(len(q), i) for i, q in enumerate(parts)])
    pts, first = np.unique(np.concatenate(parts).round(6), axis=0, return_index=True)
    return pts, lab[first]


def _purity(segs, lab):
    """Per segment, (its majority part, the share of its points in that part), sorted by part."""
    out = []
    for c in segs:
        v, n = np.unique(lab[c], return_counts=True)
        out.append((int(v[np.argmax(n)]), float(n.max() / n.sum())))
    return sorted(out)


def test_a_box_on_a_box_beside_its_top_face_is_split_into_two_and_three_stacked_into_three():
    step = 0.01  # the pipeline's voxel
    low = _hide_under(_box(0.0, 0.24, 0.0, 0.18, 0.0, 0.06, step), 0.02, 0.14, 0.02, 0.16, 0.06)
    up = _box(0.02, 0.14, 0.02, 0.16, 0.06, 0.13, step)  # on the lower box's top, which shows beside it
    p, lab = _labelled(low, up)
    judge = _Judge(p, 0.0, RIGHT, None, CFG)
    out = split_nonconvex(p, [np.arange(len(p))], judge, CFG)
    assert len(out) == 2
    pur = _purity(out, lab)
    assert [m for m, _ in pur] == [0, 1] and min(sh for _, sh in pur) >= 0.85
    # the upper part is all above the face: it rests on the lower box's top, not on the support
    upper = next(c for c in out if lab[c].mean() > 0.5)
    assert p[upper, 2].min() > 0.06
    off = replace(CFG, split_depth=0)
    assert len(split_nonconvex(p, [np.arange(len(p))], judge, off)) == 1
    # a third box on the second one's top
    up2 = _hide_under(up, 0.04, 0.10, 0.04, 0.12, 0.13)
    top = _box(0.04, 0.10, 0.04, 0.12, 0.13, 0.19, step)
    p3, lab3 = _labelled(low, up2, top)
    out3 = split_nonconvex(p3, [np.arange(len(p3))], _Judge(p3, 0.0, RIGHT, None, CFG), CFG)
    pur3 = _purity(out3, lab3)
    assert [m for m, _ in pur3] == [0, 1, 2] and min(sh for _, sh in pur3) >= 0.8


def test_touching_boxes_of_different_heights_are_split_and_a_box_or_a_pot_is_not():
    step = 0.01
    tall = _box(0.0, 0.14, 0.0, 0.14, 0.0, 0.25, step)
    short = _box(0.15, 0.30, 0.0, 0.14, 0.0, 0.15, step)  # 1 cm apart: one segment for the clustering
    p, lab = _labelled(tall, short)
    out = split_nonconvex(p, [np.arange(len(p))], _Judge(p, 0.0, RIGHT, None, CFG), CFG)
    pur = _purity(out, lab)
    assert [m for m, _ in pur] == [0, 1] and min(sh for _, sh in pur) >= 0.8  # the cells along the seam
    for q in (_box(0.0, 0.3, 0.0, 0.15, 0.0, 0.12, step), tall):  # convex: no face under its top
        assert len(split_nonconvex(q, [np.arange(len(q))], _Judge(q, 0.0, RIGHT, None, CFG), CFG)) == 1
    # a pot: its inside bottom is an upward face under its rim, but inside the rim's outline (a cavity);
    # without that test its bottom and its wall would each stand as an object
    th = np.linspace(0.0, 2 * np.pi, 100, endpoint=False)
    zz = np.arange(0.0, 0.1201, step)
    wall = np.stack([np.repeat(0.08 * np.cos(th), len(zz)), np.repeat(0.08 * np.sin(th), len(zz)),
                     np.tile(zz, len(th))], axis=1)
    g = np.arange(-0.075, 0.0751, step)
    gx, gy = np.meshgrid(g, g)
    inside = np.hypot(gx, gy).ravel() < 0.075
    bottom = np.stack([gx.ravel()[inside], gy.ravel()[inside], np.full(inside.sum(), 0.008)], axis=1)
    pot = np.concatenate([wall, bottom])
    assert len(split_nonconvex(pot, [np.arange(len(pot))], _Judge(pot, 0.0, RIGHT, None, CFG), CFG)) == 1
    no_cavity = replace(CFG, split_cavity_share=1.01)
    assert len(split_nonconvex(pot, [np.arange(len(pot))], _Judge(pot, 0.0, RIGHT, None, no_cavity),
                               no_cavity)) == 2


@pytest.mark.skipif(not (OSD / "learn17_labels.npz").exists(),
                    reason="needs ../shared/data/labelled/osd_learn")
def test_on_a_real_scan_two_stacked_boxes_are_two_objects_the_upper_resting_on_the_lower():
    """mOSD learn17 (Kinect, stacked boxes): the clustering joins the two boxes; the face split makes one
    object of each box's labelled points (IoU >= 0.5), the upper one supported by the lower one."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import _o3d_cloud, load_input

    cloud = load_input(OSD / "learn17.pcd")
    lab = np.load(OSD / "learn17_labels.npz")["label"].astype(np.int64)
    raw = np.asarray(_o3d_cloud(OSD / "learn17.pcd")[0], float)  # the organised cloud, NaN included
    lab = lab[np.isfinite(raw).all(axis=1)]  # the reader drops the invalid points
    assert len(lab) == len(np.asarray(cloud.points))
    gt = np.where(lab >= 20, lab // 10, -1)
    spec, seg = perceive(cloud)
    pred = np.asarray(seg.labels)
    best = []
    for g in np.unique(gt[gt >= 0]):
        m = gt == g
        ious = [float((m & (pred == k)).sum() / (m | (pred == k)).sum()) for k in range(len(spec.objects))]
        best.append((int(np.argmax(ious)), max(ious)))
    assert len(best) == 2 and all(iou >= 0.5 for _, iou in best)
    (ka, _), (kb, _) = best
    assert ka != kb  # two objects, not one
    a, b = spec.objects[ka], spec.objects[kb]
    assert {a.support, b.support} in ({"floor", a.name}, {"floor", b.name})  # one rests on the other


def test_stability_settings_are_checked():
    with pytest.raises(InputError, match="stab_directions"):
        PerceptionConfig(stab_directions=0)
    with pytest.raises(InputError, match="stab_min_margin"):
        PerceptionConfig(stab_min_margin=-0.01)


@pytest.mark.slow
@pytest.mark.skipif(not (DEV2 / "scans").exists(), reason="needs ../shared/data/oracle_dev2 (rendered rooms)")
def test_on_a_rendered_room_stability_joins_only_points_of_one_true_object():
    """dev2 scene_06: a bottle on the counter is found in two segments; the stage (its centre-of-mass test)
    joins them, and every reported object is then mostly one true object."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input

    cloud = load_input(DEV2 / "scans" / "scene_06.ply")
    gt = np.load(DEV2 / "scans" / "scene_06_labels.npy")

    def majority(cfg):
        _, seg = perceive(cloud, cfg)
        lab = np.asarray(seg.labels)
        out = []
        for k in range(len(seg.names)):
            g = gt[lab == k]
            vals, cnt = np.unique(g, return_counts=True)
            out.append((int(vals[np.argmax(cnt)]), float(cnt.max() / cnt.sum())))
        return out

    on = majority(CFG)
    off = majority(replace(CFG, stab_min_margin=0.0, stab_contact_points=0, stab_neck_share=0.0))
    split_on = len([m for m, _ in on if m >= 0]) - len({m for m, _ in on if m >= 0})
    split_off = len([m for m, _ in off if m >= 0]) - len({m for m, _ in off if m >= 0})
    assert split_off >= 1 and split_on < split_off  # the stage joined a true object's pieces
    assert all(share >= 0.8 for m, share in on if m >= 0)  # and only pieces of one object

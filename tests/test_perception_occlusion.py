"""Stage 4d (perception.occlusion): the pieces of an object seen behind another are joined when the
sensor's view explains the gap between them. Synthetic scans rendered by ray casting against boxes (a box
behind a taller one that hides its middle: joined; the same two pieces with nothing in front, and two
separate boxes with a third between them: not), and the real mOSD scans of occluded objects against
their per-point labels."""
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.occlusion import join_occluded

CFG = PerceptionConfig()
EYE = np.array([0.0, 0.0, 0.6])
OSD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "labelled" / "osd_learn"


def _hits(eye, pts, lo, hi):
    """[N] bool: the segment from ``eye`` to each point passes through the box [lo, hi] before the point."""
    d = pts - eye
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - eye) / d, (hi - eye) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return (tmax >= tmin) & (tmax > 0) & (tmin < 1 - 1e-6)


def _faces(lo, hi, step=0.01):
    """Points on a box's -x face and its top (the faces a sensor at -x, above, sees)."""
    y, z = np.meshgrid(np.arange(lo[1], hi[1], step), np.arange(lo[2], hi[2], step))
    front = np.c_[np.full(y.size, lo[0]), y.ravel(), z.ravel()]
    x, y = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
    top = np.c_[x.ravel(), y.ravel(), np.full(x.size, hi[2])]
    return np.concatenate([front, top])


def _scene(boxes):
    """The visible points of each box (seen from EYE; a point hidden by another box is dropped)."""
    out = []
    for k, (lo, hi) in enumerate(boxes):
        q = _faces(np.array(lo), np.array(hi))
        seen = np.ones(len(q), bool)
        for j, (lo2, hi2) in enumerate(boxes):
            if j != k:
                seen &= ~_hits(EYE, q, np.array(lo2), np.array(hi2))
        out.append(q[seen])
    return out


BACK = ((0.8, -0.12, 0.0), (0.95, 0.12, 0.2))  # a box 24 cm wide, 0.8 m from the sensor
FRONT = ((0.4, -0.02, 0.0), (0.46, 0.02, 0.45))  # a tall narrow box nearer, hiding the back one's middle


def _pieces(back):
    left, right = back[back[:, 1] < 0], back[back[:, 1] > 0]
    return left, right


def test_pieces_behind_an_occluder_are_joined():
    back, front = _scene([BACK, FRONT])
    left, right = _pieces(back)
    gap = right[:, 1].min() - left[:, 1].max()
    assert gap > 3 * CFG.cluster_radius  # the occluder cut the back box in two
    p = np.concatenate([left, right, front])
    idx = np.cumsum([0, len(left), len(right), len(front)])
    segs = [np.arange(idx[k], idx[k + 1]) for k in range(3)]
    out = join_occluded(p, segs, 0.0, EYE[None], CFG)
    assert len(out) == 2
    assert sorted(len(s) for s in out) == sorted([len(left) + len(right), len(front)])
    # without sensor positions, or with the stage off, nothing is joined
    assert len(join_occluded(p, segs, 0.0, None, CFG)) == 3
    from dataclasses import replace

    assert len(join_occluded(p, segs, 0.0, EYE[None], replace(CFG, occl_max_gap=0.0))) == 3


def test_a_gap_in_view_is_two_objects():
    """The same two pieces with nothing in front and a wall behind: the sensor saw the gap empty (the wall
    through it)."""
    back, _ = _scene([BACK, FRONT])
    left, right = _pieces(back)
    wall = _scene([((1.2, -0.3, 0.0), (1.25, 0.3, 0.4)), BACK])[0]
    wall = wall[np.abs(wall[:, 1]) < 0.03]  # the part seen through the gap
    p = np.concatenate([left, right, wall])
    idx = np.cumsum([0, len(left), len(right), len(wall)])
    segs = [np.arange(idx[k], idx[k + 1]) for k in range(3)]
    assert len(join_occluded(p, segs, 0.0, EYE[None], CFG)) == 3


def test_something_between_them_is_not_hidden_inside_one_solid():
    """Two boxes side by side with a third standing between them (in the gap, not in front): not joined."""
    a = ((0.8, -0.12, 0.0), (0.95, -0.05, 0.2))
    b = ((0.8, 0.05, 0.0), (0.95, 0.12, 0.2))
    mid = ((0.84, -0.02, 0.0), (0.9, 0.02, 0.1))
    qa, qb, qm = _scene([a, b, mid])
    p = np.concatenate([qa, qb, qm])
    idx = np.cumsum([0, len(qa), len(qb), len(qm)])
    segs = [np.arange(idx[k], idx[k + 1]) for k in range(3)]
    assert len(join_occluded(p, segs, 0.0, EYE[None], CFG)) == 3


@pytest.mark.slow
@pytest.mark.skipif(not (OSD / "learn29.pcd").exists(), reason="needs ../shared/data/labelled/osd_learn")
@pytest.mark.parametrize("name", ["learn29", "learn31"])
def test_osd_occluded_object_is_one(name):
    """mOSD learn29 and learn31 (an object seen behind another, in two disjoint labelled parts): one
    reported object holds most of both parts, and no reported object is made of points of two objects."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import _o3d_cloud, load_input

    cloud = load_input(OSD / f"{name}.pcd")
    _, seg = perceive(cloud)
    lab = np.load(OSD / f"{name}_labels.npz")["label"]
    raw = np.asarray(_o3d_cloud(OSD / f"{name}.pcd")[0], float)
    if len(lab) != len(seg.labels):
        lab = lab[np.isfinite(raw).all(axis=1)]
    obj = np.where(lab >= 20, lab // 10, -1)
    parts = {int(v) for v in np.unique(lab[lab >= 20])}
    split = [o for o in {v // 10 for v in parts} if sum(v // 10 == o for v in parts) > 1]
    assert split, "the scan has an object in disjoint parts"
    for o in split:
        held = [int(np.bincount(seg.labels[(lab == v) & (seg.labels >= 0)]).argmax())
                for v in parts if v // 10 == o and ((lab == v) & (seg.labels >= 0)).sum() > 50]
        assert len(held) >= 2 and len(set(held)) == 1, (o, held)
    for k in np.unique(seg.labels[seg.labels >= 0]):
        owners, cnt = np.unique(obj[(seg.labels == k) & (obj >= 0)], return_counts=True)
        assert (cnt >= 0.1 * cnt.sum()).sum() <= 1, (k, owners, cnt)

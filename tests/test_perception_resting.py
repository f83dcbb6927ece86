"""Stage 4b (perception.resting): a segment that leaves an empty height gap over its support does not rest
on it. Synthetic segments with known geometry, and a rendered room of ../shared/data/oracle_dev2 whose shelf
top board the sensors saw edge-on (its truth: the board's height and the bottle's settled pose)."""
import json
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.geometry import _hull
from fallrisk_jax.perception.resting import height_gap, split_unsupported
from fallrisk_jax.perception.supports import _Region

DEV2 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "oracle_dev2"
CFG = PerceptionConfig()


def _board(z, x0=-0.4, x1=0.4, y0=0.0, y1=0.3, step=0.02):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    return pts


def _column(x, y, z0, z1, n, rng, r=0.03):
    """n points on the side of a vertical cylinder (radius r) from z0 to z1."""
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([x + r * np.cos(a), y + r * np.sin(a), rng.uniform(z0, z1, n)], axis=1)


def _edge(z, n=120):
    """The front edge of a board at height z seen edge-on: a line of points over the board below."""
    return np.stack([np.linspace(-0.35, 0.35, n), np.full(n, 0.01), np.full(n, z)], axis=1)


def _setup(lower, upper, rng, edge=None):
    """(points: the board at 0.1 m, the segment (lower then upper part), then the hidden board's edge at
    ``edge`` m if given; the board's region; the segment's indices; the board's point count)."""
    board = _board(0.1)
    extra = [_edge(edge)] if edge is not None else []
    p = np.concatenate([board, lower, upper] + extra)
    nb = len(board)
    reg = _Region(0.1, np.arange(nb), 0.24, _hull(board[:, :2]), 0.8)
    seg = np.arange(nb, nb + len(lower) + len(upper))
    return p, reg, seg, nb


def test_height_gap_finds_the_widest_empty_gap_only_when_wide_enough():
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.uniform(0.10, 0.20, 200), rng.uniform(0.26, 0.50, 300)])
    cut = height_gap(z, 0.10, CFG)
    assert cut is not None and (z[:200] < cut).all() and (z[200:] >= cut).all()  # between the two parts
    z2 = np.concatenate([rng.uniform(0.10, 0.20, 200), rng.uniform(0.215, 0.50, 300)])  # 1.5 cm: noise
    assert height_gap(z2, 0.10, CFG) is None
    # a few stray points (at most rest_gap_points per bin) do not close the gap
    z3 = np.concatenate([z, [0.225, 0.245]])
    assert height_gap(z3, 0.10, CFG) is not None


def test_a_thing_above_a_strip_along_the_board_edge_rests_on_a_hidden_board_of_the_same_outline():
    rng = np.random.default_rng(1)
    # a board seen edge-on at 0.40 m (its edge not in the segment), the face of a panel below it along the
    # outline of the board under it (y = 0, up to 0.36 m), a bottle standing on the unseen board
    strip = np.stack([rng.uniform(-0.3, 0.3, 80), rng.normal(0.0, 0.003, 80), rng.uniform(0.25, 0.36, 80)], 1)
    bottle = _column(0.0, 0.12, 0.41, 0.70, 400, rng)
    p, reg, seg, nb = _setup(strip, bottle, rng, edge=0.405)
    objs, sups, new = split_unsupported(p, [(seg, 0)], [reg], CFG)
    assert len(objs) == 1 and len(new) == 1 and len(sups) == 2
    idx, si = objs[0]
    assert si == new[0] == 1
    np.testing.assert_array_equal(np.sort(idx), np.arange(nb + len(strip), nb + len(strip) + len(bottle)))
    assert sups[1].z == pytest.approx(0.41, abs=0.01)  # its base
    np.testing.assert_array_equal(sups[1].hull, reg.hull)  # the board below's outline (shared side panels)
    assert sups[0] is reg and reg.z == 0.1  # the input is not changed


def test_an_object_under_the_gap_stays_on_the_support_and_what_floats_over_it_gets_a_hidden_board():
    rng = np.random.default_rng(2)
    box = _column(0.0, 0.15, 0.10, 0.25, 300, rng, r=0.05)  # stands on the board, away from its outline
    cup = _column(0.0, 0.15, 0.30, 0.38, 200, rng, r=0.03)  # 5 cm over the box's top: it does not touch it
    p, reg, seg, nb = _setup(box, cup, rng, edge=0.30)
    objs, sups, new = split_unsupported(p, [(seg, 0)], [reg], CFG)
    assert len(new) == 1 and sups[1].z == pytest.approx(0.30, abs=0.01)
    assert sorted((len(i), si) for i, si in objs) == [(200, 1), (300, 0)]


def test_a_gap_inside_one_thing_with_no_board_seen_there_is_left_alone():
    """A clear bottle: its label and its cap are seen, its middle is not; nothing at the cap's base height
    across the board (no edge seen): one thing, not a cap on a hidden board."""
    rng = np.random.default_rng(6)
    body = _column(0.0, 0.15, 0.10, 0.20, 300, rng)
    cap = _column(0.0, 0.15, 0.26, 0.32, 200, rng, r=0.015)
    p, reg, seg, _ = _setup(body, cap, rng)
    objs, sups, new = split_unsupported(p, [(seg, 0)], [reg], CFG)
    assert not new and len(objs) == 1 and np.array_equal(objs[0][0], seg)
    p2, reg2, seg2, _ = _setup(body, cap, rng, edge=0.26)  # the same with a board's edge there: split
    assert len(split_unsupported(p2, [(seg2, 0)], [reg2], CFG)[2]) == 1


def test_a_few_points_over_a_gap_are_not_a_thing_of_their_own():
    rng = np.random.default_rng(5)
    box = _column(0.0, 0.15, 0.10, 0.25, 300, rng, r=0.05)
    specks = _column(0.0, 0.15, 0.31, 0.36, CFG.piece_factor * CFG.min_object_points - 1, rng)
    p, reg, seg, _ = _setup(box, specks, rng)
    objs, sups, new = split_unsupported(p, [(seg, 0)], [reg], CFG)
    assert not new and len(objs) == 1 and np.array_equal(objs[0][0], seg)


def test_an_object_touching_its_support_and_the_floor_objects_are_left_as_they_are():
    rng = np.random.default_rng(3)
    bottle = _column(0.0, 0.15, 0.10, 0.40, 400, rng)
    p, reg, seg, _ = _setup(bottle[:0], bottle, rng)
    objs, sups, new = split_unsupported(p, [(seg, 0), (seg, -1)], [reg], CFG)
    assert not new and [si for _, si in objs] == [0, -1]
    assert all(np.array_equal(i, seg) for i, _ in objs)


def test_two_things_over_one_board_share_one_hidden_board():
    rng = np.random.default_rng(4)
    strip = np.stack([rng.uniform(-0.3, 0.3, 80), rng.normal(0.0, 0.003, 80), rng.uniform(0.25, 0.36, 80)], 1)
    a = _column(-0.2, 0.12, 0.41, 0.70, 300, rng)
    b = _column(0.2, 0.12, 0.42, 0.60, 300, rng)
    board = _board(0.1)
    p = np.concatenate([board, strip, a, b, _edge(0.41)])
    nb = len(board)
    reg = _Region(0.1, np.arange(nb), 0.24, _hull(board[:, :2]), 0.8)
    s1 = np.arange(nb, nb + 80 + 300)
    s2 = np.arange(nb + 80 + 300, nb + 80 + 600)
    s2 = np.concatenate([np.arange(nb, nb + 40), s2])  # half the strip under the second one
    objs, sups, new = split_unsupported(p, [(s1, 0), (s2, 0)], [reg], CFG)
    assert len(new) == 1 and [si for _, si in objs] == [1, 1]
    assert sups[1].z == pytest.approx(0.415, abs=0.01)


@pytest.mark.slow
@pytest.mark.skipif(not (DEV2 / "scans").exists(), reason="needs ../shared/data/oracle_dev2 (shared data)")
def test_bottle_on_a_shelf_top_board_seen_edge_on():
    """dev2 scene_02: shelf_2's top board (1.338 m) has too few upward-facing points to be a support; the
    bottle standing on it rests there, not on the board 0.32 m below (before: centre 16 cm low)."""
    from fallrisk_jax.perception import perceive
    from fallrisk_jax.perception.io import load_input
    from fallrisk_jax.scene.spec import load_scene_json

    truth = load_scene_json(DEV2 / "scenes" / "scene_02.json")
    raw = json.loads((DEV2 / "scenes" / "scene_02.json").read_text())
    board = max(next(f for f in raw["furniture"] if f["name"] == "shelf_2")["boards"])
    bottle = next(o for o in truth.objects if o.name == "bottle_1")
    spec, seg = perceive(load_input(DEV2 / "scans" / "scene_02.ply"))
    com = np.array([spec.to_input(np.asarray(o.com))[0] for o in spec.objects])
    k = int(np.argmin(np.linalg.norm(com - np.asarray(bottle.com), axis=1)))
    assert np.linalg.norm(com[k] - np.asarray(bottle.com)) < 0.05
    sup = next(s for s in spec.info["supports"] if s["id"] == spec.objects[k].support)
    assert sup["height_above_floor"] == pytest.approx(board, abs=0.03) and sup["seen"] is False
    gt = np.load(DEV2 / "scans" / "scene_02_labels.npy")
    i = [o.name for o in truth.objects].index("bottle_1")
    assert (seg.labels[gt == i] == k).mean() > 0.9  # its points carry its label

"""Perception: synthetic scenes with known answers, bad inputs, the real scans and the dev benchmark."""
import sys
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.io import PointCloud, load_input

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SCANS = DATA / "scans"
needs_scans = pytest.mark.skipif(not SCANS.exists(),
                                 reason="needs ../shared/data/scans (shared data not present)")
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
            u, v = np.meshgrid(np.arange(-s[o[0]] / 2, s[o[0]] / 2, step),
                               np.arange(-s[o[1]] / 2, s[o[1]] / 2, step))
            p = np.zeros((u.size, 3))
            p[:, o[0]], p[:, o[1]], p[:, ax] = u.ravel(), v.ravel(), sgn * s[ax] / 2
            pts.append(p + np.asarray(c))
    return np.concatenate(pts)


def _synthetic():
    """Floor 4x4 m, a 1.2x0.8 m table top at 0.72 m with legs, two boxes on it and one on the floor."""
    floor = _plane(-2, 2, -2, 2, 0.0)
    top = _plane(-0.6, 0.6, -0.4, 0.4, 0.72)
    legs = [_box_surface((sx * 0.55, sy * 0.35, 0.35), (0.04, 0.04, 0.7)) for sx in (-1, 1) for sy in (-1, 1)]
    boxes = {"a": ((0.2, 0.1, 0.72 + 0.1), (0.1, 0.1, 0.2)),
             "b": ((-0.3, -0.1, 0.72 + 0.04), (0.16, 0.12, 0.08)),
             "c": ((1.2, 1.0, 0.15), (0.2, 0.2, 0.3))}
    objs = [_box_surface(c, s) for c, s in boxes.values()]
    # keep only what lies above the surface it rests on (the bottom face is not seen)
    objs = [o[o[:, 2] > c[2] - s[2] / 2 + 1e-3] for o, (c, s) in zip(objs, boxes.values(), strict=True)]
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
    for c, _s in boxes.values():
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
    pts, _ = _synthetic()
    # a camera 1.5 m up, pitched 35 deg down: x right, y down, z forward; and in millimetres
    a = np.radians(35.0)
    world_to_cam = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # z up -> y down, y fwd -> z fwd
    pitch = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    cam = ((pts - np.array([0, -2.5, 1.5])) @ world_to_cam.T) @ pitch.T
    spec, _ = perceive(PointCloud(cam * 1000.0, frame_hint="camera"))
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


def test_completion_of_a_cylinder_seen_from_one_side():
    """The front half of a vertical cylinder's wall, seen from -y, a few points per column at random heights:
    the completed volume reaches the top and extends behind the seen half (COM at the axis, half way up)."""
    from fallrisk_jax.perception.complete import _complete

    rng = np.random.default_rng(1)
    r, h, n = 0.05, 0.30, 150  # ~5 points per 5 mm column
    th = rng.uniform(np.pi, 2 * np.pi, n)  # the half facing -y
    pts = np.stack([0.4 + r * np.cos(th), 1.0 + r * np.sin(th), 0.72 + rng.uniform(0, h, n)], axis=1)
    vol, com, _, top = _complete(pts, 0.72, np.array([0.0, 1.0, 0.0]), 0.005)
    assert abs(com[2] - (0.72 + h / 2)) < 0.012, com
    assert np.hypot(com[0] - 0.4, com[1] - 1.0) < 0.012, com
    assert abs(top - (0.72 + h)) < 0.01
    np.testing.assert_allclose(vol, np.pi * r * r * h, rtol=0.3)


def test_completion_discounts_the_depth_noise_smear():
    """A 5 cm-radius can seen from the front and a little above (its front half and the front half of its top,
    the rest hidden at the grazing angle), each point scattered along its ray by 1.2 cm of depth noise: the
    smear makes the seen footprint look deeper than it is, and an extrusion that took that at face value would
    stop short of the hidden back half; discounting the noise brings the COM a third nearer the axis."""
    from fallrisk_jax.perception.complete import _complete

    rng = np.random.default_rng(3)
    r, h, z0, sig = 0.05, 0.20, 0.72, 0.012
    eye = np.array([0.4, -1.2, 1.6])
    th = rng.uniform(np.pi, 2 * np.pi, 600)
    wall = np.stack([0.4 + r * np.cos(th), 1.0 + r * np.sin(th), z0 + rng.uniform(0, h, 600)], axis=1)
    rho, ph = r * np.sqrt(rng.uniform(0, 1, 400)), rng.uniform(0, 2 * np.pi, 400)
    top = np.stack([0.4 + rho * np.cos(ph), 1.0 + rho * np.sin(ph), np.full(400, z0 + h)], axis=1)
    top = top[top[:, 1] < 1.0]
    pts = np.concatenate([wall, top])
    ray = (pts - eye) / np.linalg.norm(pts - eye, axis=1, keepdims=True)
    pts = pts + rng.normal(0, sig, (len(pts), 1)) * ray
    view = np.array([0.0, 1.0, 1.0])  # looking along +y, from above the top
    _, com, _, _ = _complete(pts, z0, view, 0.005, noise=sig)
    _, com_raw, _, _ = _complete(pts, z0, view, 0.005)
    err, err_raw = np.hypot(com[0] - 0.4, com[1] - 1.0), np.hypot(com_raw[0] - 0.4, com_raw[1] - 1.0)
    assert err < 0.010 and err < 0.75 * err_raw, (err, err_raw)  # measured: 9.3 vs 14.3 mm


def _noisy_layers(tilt: float, laptop: bool, sigma: float = 0.010, seed: int = 0):
    """A 0.43 m chair seat at 0.445 m (14 points per 3 cm cell) seen with ``sigma`` depth noise, optionally
    tilted by ``tilt`` (m over its width) and with a 0.35 x 0.23 m laptop lying on it (top 2.05 cm higher):
    returns the seat's _Region."""
    from fallrisk_jax.perception import PerceptionConfig
    from fallrisk_jax.perception.geometry import _hull
    from fallrisk_jax.perception.supports import _Region

    rng = np.random.default_rng(seed)
    seat = _plane(0.0, 0.43, 0.0, 0.43, 0.445, step=0.008)
    seat[:, 2] += tilt * seat[:, 0] / 0.43
    if laptop:
        on = (np.abs(seat[:, 0] - 0.215) < 0.177) & (np.abs(seat[:, 1] - 0.2) < 0.113)
        seat[on, 2] += 0.0205
    seat[:, 2] += rng.normal(0.0, sigma, len(seat))
    idx = np.arange(len(seat))
    reg = _Region(float(np.median(seat[:, 2])), idx, 0.185, _hull(seat[:, :2]), 0.43)
    return seat, reg, PerceptionConfig()


def test_flat_object_layer_is_split_from_its_support_but_a_tilted_board_is_not():
    """A laptop 2 cm thick on a seat seen with 1 cm depth noise is inside the seat's height band; the cell
    medians show two layers and the support is the lower one. A seat tilted by as much (a ramp, one layer) and
    a plain seat keep their region."""
    from fallrisk_jax.perception.supports import _lower_layer

    p, reg, cfg = _noisy_layers(0.0, True)
    out = _lower_layer(p, reg, cfg)
    assert out is not reg
    assert abs(out.z - 0.445) < 0.004, out.z  # the seat, not the mix (0.455)
    assert abs(reg.z - 0.445) > 0.006  # the mix
    on = (np.abs(p[out.idx, 0] - 0.215) < 0.15) & (np.abs(p[out.idx, 1] - 0.2) < 0.09)
    assert on.mean() < 0.02  # the laptop's points left the support
    for tilt in (0.0, 0.0205, 0.04):
        p, reg, cfg = _noisy_layers(tilt, False)
        assert _lower_layer(p, reg, cfg) is reg, tilt


def _counter_with_cube_at_its_corner(hidden: float):
    """A 1.2 x 0.6 m counter top at 0.9 m (front and side faces down to the floor) with a 15 cm cube at its
    corner, overhanging both edges by 3 cm; the top is unseen within ``hidden`` of the cube (occlusion, and
    edge normals that blend with the faces), so the seen outline misses the corner."""
    top = _plane(0.0, 1.2, 0.0, 0.6, 0.9)
    c = np.array([1.2 - 0.045, 0.6 - 0.045, 0.9 + 0.075])  # centre 4.5 cm in from both edges: 3 cm overhang
    top = top[np.maximum(np.abs(top[:, 0] - c[0]), np.abs(top[:, 1] - c[1])) > 0.075 + hidden]
    front = np.stack(np.meshgrid(np.arange(0, 1.2, 0.01), [0.6], np.arange(0.01, 0.9, 0.01)),
                     -1).reshape(-1, 3)
    side = np.stack(np.meshgrid([1.2], np.arange(0, 0.6, 0.01), np.arange(0.01, 0.9, 0.01)),
                    -1).reshape(-1, 3)
    cube = _box_surface(c, (0.15, 0.15, 0.15))
    cube = cube[cube[:, 2] > 0.9 + 1e-3]
    front = front[(front[:, 0] < c[0] - 0.075) | (front[:, 2] < 0.6)]  # the overhang's shadow on the faces
    side = side[(side[:, 1] < c[1] - 0.075) | (side[:, 2] < 0.6)]
    floor = _plane(-1.0, 2.5, -1.0, 2.0, 0.0)
    return np.concatenate([floor, top, front, side, cube]), c, len(cube)


def test_cube_hiding_and_overhanging_the_corner_of_an_open_top():
    """The seen outline of the top stops 12 cm short of its corner, but the top is a rectangle and the cube's
    centre is over it: the whole cube is an object on the counter (not furniture, not cut at the search
    margin)."""
    pts, c, n = _counter_with_cube_at_its_corner(hidden=0.12)
    spec, seg = perceive(PointCloud(pts, frame_hint="z_up"))
    on_top = [(i, o) for i, o in enumerate(spec.objects) if o.support != "floor"]
    assert len(on_top) == 1, [(o.com, o.support) for o in spec.objects]
    i, o = on_top[0]
    np.testing.assert_allclose(o.com, c, atol=0.02)
    assert (seg.labels == i).sum() >= 0.9 * n


def test_object_on_a_hidden_table_rests_on_an_unseen_support():
    """Only the top 9 cm of a cereal box standing on a hidden 0.66 m side table are seen (top face included):
    an object on a support marked unseen, at its lowest seen point, with a warning, and scored by the engine
    on that top like on any other. A floating 2 cm post (the upper part of a hidden chair leg) is not an
    object."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    floor = _plane(-2, 2, -2, 2, 0.0)
    box = _box_surface((0.5, 0.5, 0.657 + 0.14), (0.07, 0.19, 0.28))
    box = box[box[:, 2] > 0.85]
    post = _box_surface((-1.0, 0.8, 0.6), (0.02, 0.02, 0.4))
    post = post[post[:, 2] > 0.45]
    spec, seg = perceive(PointCloud(np.concatenate([floor, box, post]), frame_hint="z_up"))
    assert len(spec.objects) == 1, [(o.com, o.support) for o in spec.objects]
    o = spec.objects[0]
    np.testing.assert_allclose(o.com[:2], (0.5, 0.5), atol=0.01)
    sup = [x for x in spec.info["supports"] if x["id"] == o.support]
    assert len(sup) == 1 and sup[0]["seen"] is False and abs(sup[0]["height_above_floor"] - 0.85) < 0.01
    assert any("does not show" in w and o.name in w for w in seg.warnings)
    # in the engine it stands on that top (a furniture label, not the floor's), 0.85 m up
    cfg = load_config(None, {"earthquake.pga_g": 0.5})
    scene = build_scene(spec, cfg)
    assert abs(float(scene.objects.base_z[0]) - 0.85) < 0.01 and int(scene.objects.support_label[0]) >= 1
    r = score_jit(scene, init_params(cfg), cfg, ("earthquake",))["earthquake"]
    assert np.isfinite(np.asarray(r.risk_J)).all() and np.isfinite(np.asarray(r.p_fall)).all()


def test_long_component_along_the_outline_is_split_from_what_lies_against_it():
    """A 1 m rail of points along a board's back edge with a 24 x 20 cm book lying against it, one component
    (longer than any object): the book comes off as a piece of its own and the rail stays furniture-long; a
    long component away from the outline, a stray noise cluster beside the rail and a short component stay
    as they are."""
    from fallrisk_jax.perception import PerceptionConfig
    from fallrisk_jax.perception.furniture import _split_rim

    cfg = PerceptionConfig()
    hull = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.3], [0.0, 0.3]])
    rail = _plane(0.0, 1.0, 0.285, 0.30, 0.13, step=0.005)
    book = _plane(0.33, 0.57, 0.08, 0.28, 0.126, step=0.01)
    stray = _plane(0.80, 0.83, 0.25, 0.265, 0.12, step=0.006)  # < 4 x min_object_points: left with the rail
    bar = _plane(0.1, 0.9, 0.12, 0.16, 0.12, step=0.01)  # 0.8 m, in the middle of the board
    p = np.concatenate([rail, book, stray, bar])
    n1, n2, n3 = len(rail), len(rail) + len(book), len(rail) + len(book) + len(stray)
    joined, lone = np.arange(n3), np.arange(n3, len(p))
    out = _split_rim(p, [joined, lone, np.arange(n1, n1 + 20)], hull, cfg)
    sizes = sorted(len(c) for c in out)
    assert sizes == sorted([n1 + len(stray), len(book), len(bar), 20]), (sizes, n1, len(book), len(stray))
    book_piece = [c for c in out if len(c) == len(book)][0]
    assert set(book_piece.tolist()) == set(range(n1, n2))


def _sphere(c, r, step=0.01):
    """Points on a sphere of radius ``r`` about ``c``, about ``step`` apart."""
    n = int(4 * np.pi * r * r / step ** 2)
    k = np.arange(n) + 0.5
    phi, th = np.arccos(1 - 2 * k / n), np.pi * (1 + 5 ** 0.5) * k
    return np.asarray(c) + r * np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)],
                                        axis=1)


def test_what_sits_above_a_board_on_a_face_climbing_to_it_is_lifted_onto_the_board():
    """A cabinet's front face rising from a desk (0.72 m) to the cabinet top (1.10 m) with a 0.3 m ball on the
    top's hidden end (the seen top stops 0.2 m short of it), in two components on the desk (the ball's far
    part with the face beyond the seen top's reach, and its near part with the face within it): the whole ball
    is lifted onto the board (the far part because the near part shows the board goes on there) and the faces
    are the board's furniture. A lamp as tall standing across the board (0.3 m off its long side) and a ball
    with no face reaching the board stay whole."""
    from fallrisk_jax.perception import PerceptionConfig
    from fallrisk_jax.perception.furniture import _lift_onto_boards

    cfg = PerceptionConfig()
    hull = np.array([[0.0, 0.0], [0.6, 0.0], [0.6, 0.3], [0.0, 0.3]])
    boards = [(5, 1.10, hull, 0.016)]
    x, z = np.meshgrid(np.arange(-0.5, -0.2, 0.01), np.arange(0.72, 1.105, 0.01))
    face = np.stack([x.ravel(), np.full(x.size, 0.0), z.ravel()], axis=1)
    ball = _sphere((-0.35, 0.15, 1.26), 0.15)
    ball = ball[ball[:, 2] > 1.12]
    far_f, far_b = face[:, 0] <= -0.42, ball[:, 0] <= -0.42
    lamp = np.concatenate([_box_surface((0.3, -0.3, 0.95), (0.03, 0.03, 0.46)),
                           _sphere((0.3, -0.3, 1.25), 0.08)])
    p = np.concatenate([face[far_f], ball[far_b], face[~far_f], ball[~far_b], lamp, ball])
    n = np.cumsum([0, far_f.sum(), far_b.sum(), (~far_f).sum(), (~far_b).sum(), len(lamp), len(ball)])
    r = [np.arange(n[k], n[k + 1]) for k in range(6)]
    comps = [np.concatenate(r[0:2]), np.concatenate(r[2:4]), r[4], r[5]]
    left, lifted, faces = _lift_onto_boards(p, comps, 0.72, boards, cfg)
    assert sorted(len(c) for c, _ in lifted) == sorted([len(r[1]), len(r[3])])
    assert {si for _, si in lifted} == {5}
    assert {len(c) for c in faces} == {len(r[0]), len(r[2])}
    assert [len(c) for c in left] == [len(lamp), len(ball)]

def test_a_flat_thing_of_another_hue_on_a_support_is_an_object():
    """A 25 x 20 cm purple sheet lying on a beige top (in the top's height band: the depth cannot tell it),
    beside a highlight (the top's colour washed out towards white) and a shadow (the top's colour darker): the
    sheet is an object, the highlight and the shadow are not; without colour nothing is."""
    from fallrisk_jax.perception import PerceptionConfig
    from fallrisk_jax.perception.segment import _colour_objects

    cfg = PerceptionConfig()
    p = _plane(0.0, 1.0, 0.0, 0.6, 0.72)
    col = np.tile([0.80, 0.74, 0.62], (len(p), 1))
    sheet = (p[:, 0] > 0.1) & (p[:, 0] < 0.35) & (p[:, 1] > 0.1) & (p[:, 1] < 0.3)
    light = (p[:, 0] > 0.5) & (p[:, 0] < 0.75) & (p[:, 1] > 0.1) & (p[:, 1] < 0.3)
    shade = (p[:, 0] > 0.5) & (p[:, 0] < 0.9) & (p[:, 1] > 0.35)
    col[sheet] = [0.50, 0.20, 0.55]
    col[light] = 0.4 * col[light] + 0.6
    col[shade] *= 0.45
    sup = np.arange(len(p))
    out = _colour_objects(p, sup, col, cfg)
    assert len(out) == 1 and set(out[0].tolist()) == set(np.flatnonzero(sheet).tolist()), \
        [len(c) for c in out]
    assert _colour_objects(p, sup, None, cfg) == []


def _chair_with_star_base():
    """A swivel chair: seat 0.45x0.45 at 0.46 m, a column, five 0.3 m legs at 4 cm height on the floor."""
    parts = [_box_surface((1.0, 1.0, 0.46), (0.45, 0.45, 0.03)),
             _box_surface((1.0, 1.0, 0.25), (0.05, 0.05, 0.40))]
    for k in range(5):
        a = 2 * np.pi * k / 5
        c = (1.0 + 0.15 * np.cos(a), 1.0 + 0.15 * np.sin(a), 0.04)
        leg = _box_surface((0, 0, 0), (0.30, 0.04, 0.04))
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        parts.append(leg @ rot.T + np.asarray(c))
        parts.append(_box_surface((1.0 + 0.3 * np.cos(a), 1.0 + 0.3 * np.sin(a), 0.03), (0.05, 0.05, 0.06)))
    pts = np.concatenate(parts)
    return pts[pts[:, 2] > 1e-3]


def test_chair_star_base_is_furniture_and_bottle_is_an_object():
    floor = _plane(-2, 2, -2, 2, 0.0)
    bottle = _box_surface((-1.0, -0.8, 0.15), (0.07, 0.07, 0.30))
    bottle = bottle[bottle[:, 2] > 1e-3]
    spec, _ = perceive(PointCloud(np.concatenate([floor, _chair_with_star_base(), bottle]),
                                  frame_hint="z_up"))
    on_floor = [o for o in spec.objects if o.support == "floor"]
    assert len(on_floor) == 1, [(o.center, o.size) for o in on_floor]
    np.testing.assert_allclose(on_floor[0].com[:2], (-1.0, -0.8), atol=0.02)


def test_clusters_beyond_sensor_range_are_not_assessed():
    pts, _ = _synthetic()
    far = _box_surface((1.2, 7.5, 0.15), (0.2, 0.2, 0.3))
    far = far[far[:, 2] > 1e-3]
    floor_far = _plane(-1, 3, 2, 9, 0.0, step=0.03)
    cloud = PointCloud(np.concatenate([pts, floor_far, far]), frame_hint="z_up")
    cloud.viewpoints = np.array([[0.0, -1.5, 1.5]])
    spec, _ = perceive(cloud)
    coms = np.array([o.com for o in spec.objects])
    assert len(spec.objects) == 3, coms  # the three near boxes, not the one 9 m from the sensor
    assert (np.linalg.norm(coms[:, :2] - np.array([1.2, 7.5]), axis=1) > 0.5).all()


def _seen_with_noise(pts, normals, eye, rng, noise_k=0.0015):
    """The points of ``pts`` facing ``eye`` (outward ``normals``), each moved along its ray by depth noise of
    sigma ``noise_k * range^2`` (the noise model of ``PerceptionConfig.noise_k``)."""
    ray = pts - eye
    rng_ = np.linalg.norm(ray, axis=1)
    keep = np.einsum("ij,ij->i", normals, ray) < 0
    ray, rng_, pts = ray[keep] / rng_[keep, None], rng_[keep], pts[keep]
    return pts + (rng.normal(0.0, 1.0, len(pts)) * noise_k * rng_ ** 2)[:, None] * ray


def _ball_box_cylinder_on_a_table(seed=0):
    """A 1.6 x 0.8 m table top at 0.72 m with a 0.2 m-radius ball, a 0.3 x 0.3 x 0.35 m box and an upright
    cylinder (0.15 m radius, 0.4 m tall) on it, each seen from one sensor 1.6 m in front and 1.5 m up (only
    the faces turned to it, with its depth noise, 4-5 mm at their range)."""
    rng = np.random.default_rng(seed)
    eye = np.array([0.0, -1.6, 1.5])
    z0 = 0.72
    ball_c, r = np.array([-0.45, 0.05, z0 + 0.2]), 0.2
    ball = _sphere(ball_c, r, step=0.006)
    ball = _seen_with_noise(ball, (ball - ball_c) / r, eye, rng)
    box_c, box_s = np.array([0.0, 0.1, z0 + 0.175]), np.array([0.3, 0.3, 0.35])
    box = _box_surface(box_c, box_s)
    box = box[box[:, 2] > z0 + 1e-3]
    rel = (box - box_c) / (box_s / 2)
    ax = np.abs(rel).argmax(axis=1)
    box_n = np.zeros_like(box)
    box_n[np.arange(len(box)), ax] = np.sign(rel[np.arange(len(box)), ax])
    box = _seen_with_noise(box, box_n, eye, rng)
    cyl_c, cr, ch = np.array([0.45, 0.0]), 0.15, 0.4
    th, zz = np.meshgrid(np.arange(0, 2 * np.pi, 0.006 / cr), np.arange(z0 + 0.003, z0 + ch, 0.006))
    wall_n = np.stack([np.cos(th.ravel()), np.sin(th.ravel()), np.zeros(th.size)], axis=1)
    wall = np.c_[cyl_c + cr * wall_n[:, :2], zz.ravel()]
    disc = _plane(cyl_c[0] - cr, cyl_c[0] + cr, cyl_c[1] - cr, cyl_c[1] + cr, z0 + ch, step=0.006)
    disc = disc[np.hypot(disc[:, 0] - cyl_c[0], disc[:, 1] - cyl_c[1]) < cr]
    cyl = np.concatenate([_seen_with_noise(wall, wall_n, eye, rng),
                          _seen_with_noise(disc, np.tile([0.0, 0.0, 1.0], (len(disc), 1)), eye, rng)])
    floor = _plane(-2, 2, -2, 2, 0.0)
    top = _plane(-0.8, 0.8, -0.4, 0.4, z0)
    legs = [_box_surface((sx * 0.75, sy * 0.35, 0.35), (0.04, 0.04, 0.7)) for sx in (-1, 1) for sy in (-1, 1)]
    cloud = PointCloud(np.concatenate([floor, top] + legs + [ball, box, cyl]), frame_hint="z_up")
    cloud.viewpoints = eye[None]
    return cloud, (ball_c, r), box_c, cyl_c


def test_a_ball_on_a_table_is_completed_as_a_sphere_and_a_box_and_a_cylinder_are_not():
    """The ball's near half (seen from one side and above, with depth noise) becomes a sphere resting on the
    table: radius and centre within 1 cm, volume and centre of mass the sphere's; the box and the cylinder of
    about the same size beside it are not spheres (measured: the ball's fit r 0.2000 m, RMS 0.012 r; the box's
    and the cylinder's best resting spheres RMS 0.134 r and 0.120 r, over the 0.08 r limit): the box stays a
    box, the cylinder is an upright cylinder of its radius (shapes.cylinder, from its visible arc)."""
    cloud, (ball_c, r), box_c, cyl_c = _ball_box_cylinder_on_a_table()
    spec, _ = perceive(cloud)
    assert len(spec.objects) == 3, [(o.center, o.size) for o in spec.objects]
    by_x = sorted(spec.objects, key=lambda o: o.com[0])
    ball, box, cyl = by_x
    assert ball.shape == "sphere", ball
    assert ball.size[0] == ball.size[1] == ball.size[2]
    assert abs(ball.size[0] / 2 - r) < 0.01, ball.size
    np.testing.assert_allclose(ball.center, ball_c, atol=0.01)
    assert ball.com == ball.center and ball.yaw == 0.0
    np.testing.assert_allclose(ball.volume, 4.0 / 3.0 * np.pi * (ball.size[0] / 2) ** 3, rtol=1e-6)
    assert abs(ball.center[2] - ball.size[2] / 2 - 0.72) < 0.005  # it rests on the table top
    assert box.shape == "box" and cyl.shape == "cylinder", (box, cyl)
    assert abs(cyl.size[0] / 2 - 0.15) < 0.01 and cyl.size[0] == cyl.size[1], cyl.size
    np.testing.assert_allclose(box.com[:2], box_c[:2], atol=0.03)
    np.testing.assert_allclose(cyl.com[:2], cyl_c, atol=0.03)


@pytest.fixture(scope="module")
def real():
    out = {}
    for p in sorted(SCANS.iterdir()) if SCANS.exists() else []:
        out[p.name] = perceive(load_input(p))
    return out


@needs_scans
def test_every_real_scan_runs_end_to_end(real):
    assert len(real) == 6
    for name, (spec, _seg) in real.items():
        assert spec.info["floor"]["plane"] and len(spec.info["up"]) == 3, name
        for o in spec.objects:
            assert o.volume > 0 and np.isfinite(o.com).all(), name
            assert o.support == "floor" or any(s.id == o.support for s in spec.surfaces), name


@needs_scans
def test_tum_desk(real):
    spec, _ = real["tum_desk"]
    assert spec.info["floor"]["visible"]
    desk = [s for s in spec.info["supports"]
            if 0.70 <= s["height_above_floor"] <= 0.76 and s["area_m2"] > 0.3]
    assert desk, spec.info["supports"]
    raised = {s["id"] for s in spec.info["supports"] if s["height_above_floor"] >= 0.70}
    on = [o for o in spec.objects if o.support in raised]
    assert len(on) >= 8, len(on)


@needs_scans
def test_tum_desk_floor(real):
    """The chairs' star bases and casters, and the office far behind (beyond the sensor's range), are not
    objects on the floor (there used to be 19; the waste bin and a few caster pieces remain)."""
    spec, _ = real["tum_desk"]
    on_floor = [o for o in spec.objects if o.support == "floor"]
    assert len(on_floor) <= 6, [(o.center, o.size) for o in on_floor]
    for o in spec.objects:  # input (camera) frame: the sensor is at the origin
        assert np.linalg.norm(spec.to_input(np.array(o.com))[0]) <= 6.0, o.name


@needs_scans
def test_bottles_standing_on_the_floor_low_risk(real):
    """Bottles (and a milk carton) standing on the floor cannot fall off anything: p_fall 0 and a small risk_J
    under earthquake (a 1 kg object falling off a 0.75 m desk is ~7 J)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    cfg = load_config(None, {})
    for name in ("pcl_floor_bottles_chair.pcd", "pcl_milk_carton_bottles_on_carpet.pcd"):
        spec, _ = real[name]
        floor = [i for i, o in enumerate(spec.objects) if o.support == "floor"]
        assert len(floor) >= 2, name
        r = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, ("earthquake",))["earthquake"]
        assert float(np.max(np.asarray(r.p_fall)[floor])) < 0.01, name
        assert float(np.max(np.asarray(r.risk_J)[floor])) < 0.5, name


def _tum_shelf_and_magazine(real):
    """TUM desk, earthquake 0.5 g: (risk_J of the objects standing on the raised shelf, the cabinet top at
    ~1.14 m, as [(object, risk_J)], the magazine's risk_J). The magazine: the flat object (under 3 cm) lying
    on the desk (0.70-0.76 m) with a footprint of a magazine (15-40 cm both ways)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    spec, _ = real["tum_desk"]
    height = {s["id"]: s["height_above_floor"] for s in spec.info["supports"]}
    cfg = load_config(None, {"earthquake.pga_g": 0.5})
    res = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, ("earthquake",))
    risk = np.asarray(res["earthquake"].risk_J)
    shelf = [(o, float(risk[i])) for i, o in enumerate(spec.objects)
             if abs(height.get(o.support, 0.0) - 1.14) < 0.03]
    mags = [i for i, o in enumerate(spec.objects) if 0.70 <= height.get(o.support, 0.0) <= 0.76
            and o.size[2] < 0.03 and min(o.size[:2]) >= 0.15 and max(o.size[:2]) <= 0.40]
    assert len(mags) == 1, [spec.objects[i] for i in mags]
    return shelf, float(risk[mags[0]])


@needs_scans
def test_tum_bottles_on_the_raised_shelf_outrank_the_magazine(real):
    """The issue's "the bottles ... on the raised shelf outrank the magazine under earthquake": the report
    ranks by risk_J, so a bottle (an object on the cabinet top at ~1.14 m, 8-30 cm tall, under 20 cm across)
    has a higher risk_J than the magazine lying flat on the desk (which cannot tip). The green-capped bottle
    on the top's right end is seen, in two pieces; the two clear bottles beside the globe let the depth
    through to the wall behind and are not objects. The globe is on the shelf as well (its ranking: the test
    below)."""
    shelf, mag = _tum_shelf_and_magazine(real)
    bottles = [j for o, j in shelf if 0.08 <= o.size[2] <= 0.30 and max(o.size[:2]) <= 0.20]
    assert bottles and max(bottles) > mag, (bottles, mag)
    # the globe (at least 30 cm every way) stands on the shelf too, apart from the cabinet's front
    assert sum(min(o.size) >= 0.3 for o, _ in shelf) == 1, [o for o, _ in shelf]


@needs_scans
def test_tum_globe_on_the_raised_shelf_outranks_the_magazine(real):
    """The issue's "the globe on the raised shelf outranks the magazine": the globe (the object on the cabinet
    top at ~1.14 m at least 30 cm in every direction) has a higher risk_J than the magazine. As a box (0.40 x
    0.35 x 0.41 m) it neither tipped nor slid at 0.5 g (risk_J 0, as the magazine's); as the ball it is, it
    rolls off."""
    shelf, mag = _tum_shelf_and_magazine(real)
    globes = [j for o, j in shelf if min(o.size) >= 0.3]
    assert len(globes) == 1, [o for o, _ in shelf]
    assert globes[0] > mag, (globes, mag)


@needs_scans
def test_tum_globe_is_a_sphere_and_nothing_else_in_the_real_scans_is(real):
    """The TUM desk's inflatable globe (the object on the cabinet top at ~1.14 m at least 30 cm every way) is
    completed as a sphere resting on that top (measured: r 0.204 m, fit RMS 1.2 cm); no other object there,
    nor in the other real scans (bottles, a milk carton, boxes, a mug, chairs, a table), is a sphere."""
    spec, _ = real["tum_desk"]
    height = {s["id"]: s["height_above_floor"] for s in spec.info["supports"]}
    globes = [o for o in spec.objects if abs(height.get(o.support, 0.0) - 1.14) < 0.03 and min(o.size) >= 0.3]
    assert len(globes) == 1, [o for o in spec.objects if min(o.size) >= 0.3]
    g = globes[0]
    assert g.shape == "sphere" and 0.17 <= g.size[0] / 2 <= 0.24, g
    assert abs(g.center[2] - g.size[2] / 2 - height[g.support]) < 0.001, (g, height[g.support])
    for name, (s, _) in real.items():
        balls = [o.name for o in s.objects if o.shape == "sphere"]
        assert balls == ([g.name] if name == "tum_desk" else []), (name, balls)


@needs_scans
def test_pcl_lms400_table(real):
    spec, _ = real["pcl_table_scene_lms400_1cm.pcd"]
    tables = [s for s in spec.info["supports"] if abs(s["height_above_floor"] - 0.68) < 0.04]
    assert tables, spec.info["supports"]
    assert any(o.support == tables[0]["id"] for o in spec.objects)


@needs_dev
def test_dev_benchmark():
    """Issue 4's acceptance on the six dev scans: recall and precision >= 0.9 at IoU >= 0.5, median COM error
    <= 2 cm (measured: 58/64 matched of 62 predicted, 0.906 / 0.935, 19.0 mm)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_segmentation import evaluate

    rows = [evaluate(f"dev:scene_0{i}", score=False) for i in range(6)]
    g = sum(r["gt"] for r in rows)
    m = sum(r["matched_iou"] for r in rows)
    p = sum(r["pred"] for r in rows)
    errs = [e for r in rows for e in r["iou_errs"]]
    assert m / g >= 0.9 and m / p >= 0.9 and np.median(errs) <= 0.02


def test_no_floor_warning_stays_the_floors_when_an_object_rests_on_a_hidden_top():
    """A 1 x 1 m lowest surface (under floor_visible_area: "no floor visible") and a flat box held 0.5 m above
    it by nothing the scan shows: the floor's warning in the report is the no-floor one, not the hidden top's
    (the last warning, which it used to be)."""
    plane = _plane(-0.5, 0.5, -0.5, 0.5, 0.0)
    box = _box_surface((0.0, 0.0, 0.53), (0.25, 0.25, 0.06))
    box = box[box[:, 2] > 0.5 + 1e-3]
    spec, seg = perceive(PointCloud(np.concatenate([plane, box]), frame_hint="z_up"))
    assert not spec.info["floor"]["visible"]
    assert "no floor visible" in spec.info["floor"]["warning"], spec.info["floor"]["warning"]
    assert any("does not show" in w for w in seg.warnings), seg.warnings
    held = [o for o in spec.objects if o.support.startswith("unseen_")]
    assert len(held) == 1 and abs(held[0].com[2] - 0.53) < 0.02, spec.objects

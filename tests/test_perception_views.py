"""Surfaces seen from above or below, depth noise on a far floor, the floor found by its structure: the real
scans with surfaces added as their sensor would see them.

Every surface added to a real scan here is synthesized from the sensor model, not recorded: points of a
plane, each on the sight line from the scan's own sensor (its VIEWPOINT: the camera at the origin of the
camera frame), moved along that line by the scan's depth noise (sigma = perception.noise_k x range^2, the
PrimeSense / Kinect model the renderer of the dev rooms uses too). Open3D estimates their normals as it does
the scan's; oriented toward the sensor they face it, i.e. down for a plane above the sensor. The last tests
are synthetic scenes checked against closed forms (sight lines, the noise's vertical share) and structure.
"""
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception import PerceptionConfig
from fallrisk_jax.perception.io import PointCloud, load_input
from fallrisk_jax.perception.pipeline import frame_stages, perceive
from fallrisk_jax.perception.supports import select_supports

ROOT = Path(__file__).resolve().parents[1]
SCANS = ROOT.parent / "shared" / "data" / "scans"
needs_scans = pytest.mark.skipif(not SCANS.exists(), reason="needs ../shared/data/scans (real scans)")


def _as_seen(cloud: PointCloud, pe: np.ndarray, cfg: PerceptionConfig, seed: int = 0,
             unit: np.ndarray | None = None) -> PointCloud:
    """``cloud`` with the engine-frame points ``pe`` [N, 3] added as its sensor would see them: each moved
    along its sight line from the sensor by Gaussian depth noise of sigma ``cfg.noise_k`` x range^2 (``unit``
    [N]: the standard normal draws, when the caller correlates them; else independent), then mapped to the
    cloud's input frame (the frame of a first perception pass)."""
    cl, fr, _ = frame_stages(cloud, cfg)
    eye = fr.eyes[0]
    d = pe - eye
    r = np.linalg.norm(d, axis=1, keepdims=True)
    if unit is None:
        unit = np.random.default_rng(seed).normal(0.0, 1.0, len(pe))
    noisy = eye + d / r * (r + unit[:, None] * cfg.noise_k * r ** 2)
    pin = (noisy + fr.t_vec) @ fr.R / cl.scale  # p_e = R p_in - t
    cols = None
    if cloud.colors is not None:
        cols = np.concatenate([cloud.colors, np.full((len(pin), 3), 0.8)])
    return PointCloud(np.concatenate([cloud.points, pin]), cols, cloud.source, cloud.kind, cloud.units, 1.0,
                      cloud.frame_hint, cloud.viewpoints)


def _forward(fr) -> np.ndarray:
    """The camera's viewing direction in the engine frame, horizontal, unit [2] (camera frame: +z ahead)."""
    f = fr.R @ np.array([0.0, 0.0, 1.0])
    return f[:2] / np.linalg.norm(f[:2])


def _plane(fr, z: float, along: tuple, across: float, step: float) -> np.ndarray:
    """A horizontal plane at height ``z`` (engine frame) ahead of the sensor: ``along`` (from, to) m from it
    along the viewing direction, +-``across`` m across, on a ``step`` grid."""
    f = _forward(fr)
    n = np.array([-f[1], f[0]])
    a, b = np.meshgrid(np.arange(along[0], along[1], step), np.arange(-across, across, step))
    xy = fr.eyes[0][:2] + a.reshape(-1, 1) * f + b.reshape(-1, 1) * n
    return np.column_stack([xy, np.full(len(xy), z)])


def _supports(cloud, cfg):
    _, fr, _ = frame_stages(cloud, cfg)
    return fr, select_supports(fr.regions, fr.floor_region, cfg)


@needs_scans
def test_a_ceiling_seen_from_below_is_no_support():
    """The TUM desk frame (sensor 1.77 m above the floor) with a ceiling at 2.6 m, 0.3-3.5 m ahead of the
    sensor and 2 m to each side, synthesized from the sensor model (module docstring): its normals, oriented
    toward the sensor, face down. The scan gains no support and keeps every one it had (at the same height;
    the ceiling's normals join the vote for up, which moves the small ones' areas by up to 15%); the control
    (every region taken as seen from above) shows the ceiling is a region large enough to be a support."""
    cfg = PerceptionConfig()
    cloud = load_input(SCANS / "tum_desk")
    fr0, before = _supports(cloud, cfg)
    ceiling = _plane(fr0, 2.6, (0.3, 3.5), 2.0, 0.03)
    roof = _as_seen(cloud, ceiling, cfg)
    fr, after = _supports(roof, cfg)
    same = all(abs(a.z - b.z) < 0.005 and abs(a.area - b.area) < 0.2 * b.area + 0.01
               for a, b in zip(after, before, strict=True))
    assert len(after) == len(before) and same, \
        [(round(r.z, 3), round(r.area, 3)) for r in after + before]
    high = [r for r in fr.regions if r.z > 2.4]
    assert high and all(r.seen_from == "below" and not r.carries for r in high), high
    assert any(r.z > 2.4 for r in _as_if_seen_from_above(fr, cfg))


def _as_if_seen_from_above(fr, cfg):
    """The control: the supports when every region is taken as seen from above."""
    import dataclasses

    regs = [r if r is fr.floor_region else dataclasses.replace(r, seen_from="above") for r in fr.regions]
    return select_supports(regs, fr.floor_region, cfg)


@needs_scans
def test_a_table_underside_seen_from_a_low_sensor_is_no_support():
    """The milk carton and bottles on a carpet (sensor 0.47 m above the floor) with the underside of a
    1.0 x 0.6 m table top at 0.75 m, 1.0-1.6 m ahead (synthesized from the sensor model, module docstring):
    seen from below, with nothing seen resting on it, it is no support (the scan has none); as a region seen
    from above (the control) it would be one."""
    cfg = PerceptionConfig()
    cloud = load_input(SCANS / "pcl_milk_carton_bottles_on_carpet.pcd")
    fr0, before = _supports(cloud, cfg)
    board = _plane(fr0, 0.75, (1.0, 1.6), 0.5, 0.01)
    under = _as_seen(cloud, board, cfg, seed=1)
    fr, after = _supports(under, cfg)
    assert len(after) == len(before) == 0, [(round(r.z, 3), r.seen_from) for r in after]
    assert any(abs(r.z - 0.75) < 0.03 and r.seen_from == "below" for r in fr.regions)
    ctrl = _as_if_seen_from_above(fr, cfg)
    assert any(abs(r.z - 0.75) < 0.03 for r in ctrl), [round(r.z, 3) for r in ctrl]


@needs_scans
def test_boxes_on_a_cabinet_above_the_sensor_rest_on_its_unseen_top():
    """office1: the sensor is 1.35 m above the floor, the cabinet's top at ~2.1 m above it; the scan shows the
    top board's underside (seen from below) and the boxes above it, seen past its front edge. The support is
    the board's top, which the scan does not show (``seen`` false), and the boxes rest on it."""
    spec, seg = perceive(load_input(SCANS / "pcl_office1_boxes_on_cabinet.pcd"))
    top = [s for s in spec.info["supports"] if 1.9 < s["height_above_floor"] < 2.3]
    assert len(top) == 1 and top[0]["seen"] is False, spec.info["supports"]
    on = [o for o in spec.objects if o.support == top[0]["id"]]
    assert on, [(o.name, o.support) for o in spec.objects]
    assert all(s["seen"] for s in spec.info["supports"] if s is not top[0])
    assert any("seen from below" in w for w in seg.warnings), seg.warnings


@needs_scans
def test_a_far_floor_seen_through_depth_noise_makes_no_objects():
    """The floor bottles scan (sensor 0.80 m above the floor) with the floor continued 4-6 m from the sensor,
    +-25 deg about the viewing direction, sampled as a 640-pixel, 57 deg wide depth camera samples it (one
    sight line every 1.6 mrad), synthesized from the sensor model (module docstring: sigma 2.4-5.4 cm there).
    A structured-light or stereo sensor matches a window of pixels (9 x 9 on the PrimeSense) for each depth,
    so its noise is correlated over such a window: here one draw per block of 8 x 8 sight lines. At most two
    flat "objects" on that floor (without the depth-noise rise test: 3, 1.3-1.4 cm high), and the bottles
    stay on the near floor."""
    cfg = PerceptionConfig()
    cloud = load_input(SCANS / "pcl_floor_bottles_chair.pcd")
    _, fr0, _ = frame_stages(cloud, cfg)
    eye = fr0.eyes[0]
    h = eye[2]
    step = np.radians(57.0) / 640
    dep = np.arange(np.arcsin(h / 6.0), np.arcsin(h / 4.0), step)  # depression angles of the sight lines
    az = np.arange(-np.radians(25.0), np.radians(25.0), step)
    f = _forward(fr0)
    dist = h / np.tan(dep)  # horizontal distance where each sight line meets the floor
    dd, aa = np.meshgrid(dist, np.arctan2(f[1], f[0]) + az)
    far = np.column_stack([eye[0] + (dd * np.cos(aa)).ravel(), eye[1] + (dd * np.sin(aa)).ravel(),
                           np.zeros(dd.size)])
    ia, idp = np.meshgrid(np.arange(len(az)) // 8, np.arange(len(dep)) // 8, indexing="ij")
    blocks = np.random.default_rng(2).normal(0.0, 1.0, (ia.max() + 1, idp.max() + 1))
    spec, _ = perceive(_as_seen(cloud, far, cfg, unit=blocks[ia, idp].ravel()))
    rng_ = [float(np.linalg.norm(spec.to_input(np.array(o.com))[0])) for o in spec.objects]
    far_objs = [o for o, r in zip(spec.objects, rng_, strict=True) if o.support == "floor" and r > 3.8]
    assert len(far_objs) <= 2, [(o.center, o.size) for o in far_objs]
    near = [o for o, r in zip(spec.objects, rng_, strict=True) if o.support == "floor" and r < 3.0]
    assert len(near) >= 2, [(o.center, o.size) for o in spec.objects]


@needs_scans
def test_the_floor_is_found_by_its_structure_whatever_its_seen_area():
    """The laser scan of a table (lms400): 1.39 m^2 of floor seen (under ``floor_visible_area``), the sensor
    1.18 m above it and the table standing on it: the floor is visible. The stereo mug scan shows a table top
    only (0.18 m^2, nothing below it): no floor."""
    table, _ = perceive(load_input(SCANS / "pcl_table_scene_lms400_1cm.pcd"))
    assert table.info["floor"]["area_m2"] < PerceptionConfig().floor_visible_area
    assert table.info["floor"]["visible"] and table.info["floor"]["warning"] is None, table.info["floor"]
    mug, _ = perceive(load_input(SCANS / "pcl_table_scene_mug_stereo.pcd"))
    assert not mug.info["floor"]["visible"], mug.info["floor"]


def _grid(x0, x1, y0, y1, z, step=0.01):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


def _view_side_of(plane: np.ndarray, rest: np.ndarray, eye: np.ndarray):
    """The region of the horizontal points ``plane`` (unoriented normals: +-z at random, as Open3D gives them)
    with the points ``rest`` beside it, classified by ``view_side`` for the sensor at ``eye``."""
    from fallrisk_jax.perception.geometry import _hull, _min_area_rect
    from fallrisk_jax.perception.gravity import seen_from_above
    from fallrisk_jax.perception.supports import _Region, view_side

    cfg = PerceptionConfig()
    p = np.concatenate([plane, rest])
    sign = np.random.default_rng(0).choice([-1.0, 1.0], len(p))
    nrm = np.zeros((len(p), 3))
    nrm[:, 2] = sign
    idx = np.arange(len(plane))
    _, _, sx, sy, _ = _min_area_rect(plane[:, :2])
    reg = _Region(float(plane[0, 2]), idx, sx * sy, _hull(plane[:, :2]), max(sx, sy), 0.002)
    eyes = eye[None]
    view_side(p, [reg], seen_from_above(p, nrm, np.array([0.0, 0.0, 1.0]), eyes), eyes, cfg)
    return reg


def test_a_box_on_a_board_above_the_sensor_is_seen_past_its_edge_a_ceilings_recess_through_it():
    """Sight lines, in closed form (sensor at 1.5 m): a board at 2.0 m, 1.0-1.4 m ahead, seen from below, with
    a box's front face (1.1 m ahead, 2.1-2.3 m high) above it: the sight lines to the face meet the board's
    plane 0.69-0.92 m ahead, in front of the board: something rests on it. A ceiling at 2.6 m (0.5-2.5 m
    ahead) with a recessed light 6 cm above it (1.35-1.65 m ahead): the sight lines to the light meet the
    ceiling's plane 1.28-1.56 m ahead, inside it: seen through a hole, not resting on it. Seen from a sensor
    at 2.5 m, the board is seen from above."""
    eye = np.array([0.0, 0.0, 1.5])
    board = _grid(-0.5, 0.5, 1.0, 1.4, 2.0)
    x, z = np.meshgrid(np.arange(-0.1, 0.1, 0.01), np.arange(2.1, 2.3, 0.01))
    face = np.column_stack([x.ravel(), np.full(x.size, 1.1), z.ravel()])
    reg = _view_side_of(board, face, eye)
    assert reg.seen_from == "below" and reg.carries
    bare = _view_side_of(board, np.zeros((0, 3)), eye)
    assert bare.seen_from == "below" and not bare.carries
    ceiling = _grid(-1.0, 1.0, 0.5, 2.5, 2.6, 0.02)
    light = _grid(-0.15, 0.15, 1.35, 1.65, 2.66)
    reg = _view_side_of(ceiling, light, eye)
    assert reg.seen_from == "below" and not reg.carries
    assert _view_side_of(board, face, np.array([0.0, 0.0, 2.5])).seen_from == "above"


def test_height_noise_is_the_vertical_share_of_the_depth_noise():
    """``heightmap.height_noise``: the depth noise noise_k r^2 along the sight line, times |dz| / r (its
    vertical share): a point 4 m ahead and 3 m below the sensor (r = 5 m) has 0.0015 x 25 x 3 / 5 m; a point
    level with the sensor has none; the nearest sensor counts."""
    from fallrisk_jax.perception.heightmap import height_noise

    q = np.array([[4.0, 0.0, 0.0], [0.0, 5.0, 3.0], [0.3, 0.4, 3.0]])
    s = height_noise(q, np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 10.0]]), 0.0015)
    np.testing.assert_allclose(s, [0.0015 * 25 * 3 / 5, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("legs", [True, False])
def test_a_small_floor_is_the_floor_when_furniture_stands_on_it(legs):
    """A 1.1 x 1.1 m lowest surface (1.21 m^2, under ``floor_visible_area``) seen from a sensor 1.2 m above
    it, with a 0.6 x 0.6 m table top at 0.7 m: on four legs reaching the surface, the table stands on it and
    it is the floor; held up by nothing the scan shows, nothing stands on it: "no floor visible"."""
    rng = np.random.default_rng(0)
    plane = _grid(-0.55, 0.55, -0.55, 0.55, 0.0)
    top = _grid(-0.3, 0.3, -0.3, 0.3, 0.7)
    parts = [plane, top]
    if legs:
        z = np.arange(0.0, 0.7, 0.01)
        for cx in (-0.27, 0.27):
            for cy in (-0.27, 0.27):
                a = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
                ring = np.column_stack([cx + 0.025 * np.cos(a), cy + 0.025 * np.sin(a)])
                parts.append(np.column_stack([np.repeat(ring, len(z), axis=0), np.tile(z, len(ring))]))
    pts = np.concatenate(parts) + rng.normal(0.0, 0.001, (sum(len(x) for x in parts), 3))
    eye = np.array([[0.0, -1.2, 1.2]])
    spec, _ = perceive(PointCloud(pts, frame_hint="z_up", viewpoints=eye))
    assert spec.info["floor"]["area_m2"] < PerceptionConfig().floor_visible_area
    assert spec.info["floor"]["visible"] is legs, spec.info["floor"]


def test_without_a_sensor_a_bare_surface_above_ceiling_height_is_a_ceiling():
    """No sensor known (a z-up cloud without viewpoints): normals cannot be oriented, so a surface higher than
    ``ceiling_height`` (2.3 m) with nothing resting on it is taken for a ceiling; a table top at 0.7 m and a
    wardrobe top at 2.1 m stay supports, and a board at 2.5 m carrying a box does too."""
    rng = np.random.default_rng(0)
    floor = _grid(-1.5, 1.5, -1.5, 1.5, 0.0, 0.02)
    table = _grid(-1.2, -0.4, -1.2, -0.6, 0.7)
    wardrobe = _grid(0.5, 1.3, 0.9, 1.4, 2.1)
    ceiling = _grid(-1.5, 1.5, -1.5, 0.5, 2.6, 0.02)
    parts = [floor, table, wardrobe, ceiling]
    cfg = PerceptionConfig()
    pts = np.concatenate(parts) + rng.normal(0.0, 0.001, (sum(len(x) for x in parts), 3))
    _, fr, _ = frame_stages(PointCloud(pts, frame_hint="z_up"), cfg)
    sup = select_supports(fr.regions, fr.floor_region, cfg)
    assert [round(r.z, 1) for r in sup] == [0.7, 2.1], [(round(r.z, 3), r.seen_from) for r in sup]
    assert all(r.seen_from == "unknown" for r in fr.regions)
    board = _grid(-1.0, 0.0, 0.8, 1.3, 2.5)
    x, y = np.meshgrid(np.arange(-0.6, -0.4, 0.01), np.arange(0.95, 1.15, 0.01))
    box = np.concatenate([np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)]) for z in (2.6, 2.7)])
    pts2 = np.concatenate([pts, board, box])
    _, fr2, _ = frame_stages(PointCloud(pts2, frame_hint="z_up"), cfg)
    sup2 = select_supports(fr2.regions, fr2.floor_region, cfg)
    assert any(abs(r.z - 2.5) < 0.02 for r in sup2), [round(r.z, 3) for r in sup2]
    assert not any(r.z > 2.55 for r in sup2), [round(r.z, 3) for r in sup2]

"""MuJoCo validator: physical sanity on small scenes (few trials, one process)."""
import pytest

pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")

import numpy as np  # noqa: E402

from fallrisk_jax.errors import InputError  # noqa: E402
from fallrisk_jax.scene.spec import parse_scene  # noqa: E402
from fallrisk_jax.validate.sim import DT, SceneSim, parse_field, quake_accel, simulate, wilson  # noqa: E402


def table(name, x):
    return {"name": name, "type": "table", "pos": [x, 0.0], "size": [0.8, 0.6], "height": 0.75}


def test_quake_signal_peak_and_envelope():
    a = quake_accel(np.random.default_rng(0), 0.5)
    mag = np.hypot(a[:, 0], a[:, 1])
    assert mag.max() == pytest.approx(0.5 * 9.81)
    assert mag[-5:].max() < 0.05 * mag.max()  # decays to 0 at 3 s
    assert mag[:10].max() < 0.1 * mag.max()  # ramps up from 0


def test_quake_is_the_notes_clough_penzien_record():
    """../shared/notes/physics-sim.md: envelope (t / 0.4)^2, 1 to 2 s, exp(-3 (t - 2)); spectrum Kanai-Tajimi
    (z_g 0.6) x high-pass (w_f = 0.3 w_g, z_f 0.7) on the amplitude. The spectrum is checked through the
    records: at a fixed f_g = 3 Hz and a flat envelope, the mean periodogram of 300 records (each scaled to
    unit power) follows |H|^2 written out here from the note, in five bands from 0.3 f_g to 4 f_g (10 %)."""
    from fallrisk_jax.validate.quake import quake_envelope

    env = quake_envelope(np.array([0.0, 0.2, 0.4, 1.0, 2.0, 2.5, 3.0]))
    np.testing.assert_allclose(env, [0, 0.25, 1, 1, 1, np.exp(-1.5), np.exp(-3)], rtol=1e-12)
    fg, n = 3.0, 1500
    wg = 2 * np.pi * fg
    rng = np.random.default_rng(0)
    pw = np.zeros(n // 2 + 1)
    for _ in range(300):
        a = quake_accel(rng, 0.5, f_lo=fg, f_hi=fg, ramp=DT, strong=3.0)
        s = (np.abs(np.fft.rfft(a, axis=0)) ** 2).sum(axis=1)
        pw += s / s.sum()
    w = 2 * np.pi * np.fft.rfftfreq(n, DT)
    kt = (wg ** 4 + (2 * 0.6 * wg * w) ** 2) / ((wg ** 2 - w ** 2) ** 2 + (2 * 0.6 * wg * w) ** 2)
    wf = 0.3 * wg
    hp = w ** 4 / ((w ** 2 - wf ** 2) ** 2 + (2 * 0.7 * wf * w) ** 2)
    ref = kt * hp
    ref, pw = ref / ref.sum(), pw / pw.sum()
    f = w / (2 * np.pi)
    for lo, hi in [(0.3, 0.6), (0.6, 0.9), (0.9, 1.2), (1.2, 2.0), (2.0, 4.0)]:
        band = (f >= lo * fg) & (f < hi * fg)
        assert pw[band].sum() == pytest.approx(ref[band].sum(), rel=0.1), (lo, hi)
    assert pw[f < 0.1 * fg].sum() < 1e-3  # the high-pass: (almost) no drift


def test_wind_speed_direction_and_drag_are_the_notes():
    """physics-sim.md: speed mean x max(0, 1 + 0.25 g), g a unit-variance OU process (0.4 s), ramped over
    0.3 s; direction uniform per trial or the given one +- 15 deg; drag 0.5 rho C_d A |v| v with C_d 1.05 for
    a box and 0.9 for a cylinder, each of five upwind rays blocked within 1.0 m removing a fifth."""
    from fallrisk_jax.validate.quake import gust_factor, wind_direction

    t = np.arange(1500) * DT
    np.testing.assert_allclose(gust_factor(np.random.default_rng(0), 1500, gust=0.0), np.minimum(t / 0.3, 1))
    g = np.stack([gust_factor(np.random.default_rng(s), 1500) for s in range(400)])[:, 300:]
    assert g.mean() == pytest.approx(1.0, abs=0.02) and g.std() == pytest.approx(0.25, rel=0.05)
    lag = 200  # 0.4 s: correlation exp(-1)
    x = (g - 1) / 0.25
    assert (x[:, :-lag] * x[:, lag:]).mean() == pytest.approx(np.exp(-1), abs=0.06)
    rng = np.random.default_rng(1)
    th = np.array([wind_direction(rng) for _ in range(4000)])
    assert abs(np.exp(1j * th).mean()) < 0.05 and th.min() >= 0 and th.max() < 2 * np.pi
    th = np.degrees([wind_direction(rng, 90.0) for _ in range(4000)])
    assert 75 <= th.min() < 76 and 104 < th.max() <= 105
    assert th.std() == pytest.approx(30 / 12 ** 0.5, rel=0.05)  # uniform over 30 deg

    def coef(objects, width=0.8):
        spec = parse_scene({"furniture": [dict(table("t", 0.0), size=[width, 0.6])], "objects": objects})
        sim = SceneSim(spec, parse_field("wind_12"))
        sim._reset()
        return dict(zip([o["name"] for o in objects], sim.drag_coefficients(np.array([1.0, 0.0, 0.0])),
                        strict=True))

    box = {"name": "box", "shape": "box", "size": [0.1, 0.2, 0.3], "support": "t", "at": [0.0, 0.0]}
    can = {"name": "can", "shape": "cylinder", "radius": 0.05, "height": 0.2, "support": "t",
           "at": [0.0, 0.25]}
    c = coef([box, can])
    assert c["box"] == pytest.approx(0.5 * 1.2 * 1.05 * 0.2 * 0.3, rel=1e-3)  # along x: the 0.2 x 0.3 face
    assert c["can"] == pytest.approx(0.5 * 1.2 * 0.9 * 0.1 * 0.2, rel=1e-3)
    # shelter upwind (wind blows towards +x, so upwind is -x): a wall 0.3 m upwind blocks all five rays,
    # a low one (0.12 m, the box's centre is at 0.15 m) only the lowest, one 1.1 m away none
    wall = {"name": "wall", "shape": "box", "size": [0.02, 0.5, 0.4], "support": "t", "at": [-0.3, 0.0]}
    low = dict(wall, size=[0.02, 0.5, 0.12])
    assert coef([box, wall])["box"] == 0.0
    assert coef([box, low])["box"] == pytest.approx(0.8 * c["box"], rel=1e-3)
    far = {"name": "far", "shape": "box", "size": [0.02, 0.5, 0.4], "support": "t", "at": [-0.5, 0.0]}
    near_box = dict(box, at=[0.58, 0.0])  # 1.08 m downwind of the far wall's face, on a 1.6 m table
    assert coef([near_box, far], width=1.6)["box"] == pytest.approx(c["box"], rel=1e-3)


def test_cup_in_middle_never_falls_in_mild_quake():
    spec = parse_scene({"furniture": [table("t", 0.0)],
                        "objects": [{"name": "cup", "shape": "cylinder", "radius": 0.04, "height": 0.1,
                                     "support": "t", "at": [0, 0]}]})
    r = simulate(spec, "earthquake_0.3g", trials=8, seed=0, workers=1, progress=False)
    assert r["cup"][0] == 0.0
    assert r["cup"][1] == 0.0 and r["cup"][2] == pytest.approx(wilson(0, 8)[1])


def test_tall_bottle_at_edge_falls_more_than_flat_book():
    spec = parse_scene({"furniture": [table("t1", 0.0), table("t2", 2.0)],
                        "objects": [{"name": "bottle", "shape": "cylinder", "radius": 0.03, "height": 0.3,
                                     "support": "t1", "at": [0.36, 0.0]},
                                    {"name": "book", "shape": "box", "size": [0.2, 0.15, 0.03],
                                     "support": "t2", "at": [0.28, 0.0]}]})
    r = simulate(spec, "earthquake_0.7g", trials=16, seed=1, workers=1, progress=False)
    assert r["bottle"][0] > r["book"][0]
    assert r["bottle"][0] >= 0.25


def test_fall_counts_object_pushed_off_its_support():
    # a box overhanging its table by 70 % of its length falls (off the support) without any disturbance
    spec = parse_scene({"furniture": [table("t", 0.0)],
                        "objects": [{"name": "b", "shape": "box", "size": [0.2, 0.1, 0.1], "support": "t",
                                     "at": [0.44, 0.0]}]})
    sim = SceneSim(spec, parse_field("human"))
    fell, _ = sim.undisturbed()
    assert fell[0]


def test_human_skip_is_exact():
    # an object far from every edge cannot be reached: every trial equals the undisturbed outcome
    spec = parse_scene({"furniture": [{"name": "t", "type": "table", "pos": [0, 0], "size": [3.0, 3.0]}],
                        "objects": [{"name": "c", "shape": "cylinder", "radius": 0.04, "height": 0.1,
                                     "support": "t", "at": [0, 0]}]})
    sim = SceneSim(spec, parse_field("human"))
    for s in np.random.SeedSequence(0).spawn(5):
        assert sim._human_plan(np.random.default_rng(s)) is None


def test_wilson_and_field_errors():
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    with pytest.raises(InputError, match="unknown field"):
        parse_field("tornado")
    with pytest.raises(InputError, match="derived"):
        parse_field("human_x100_derived")
    assert parse_field("earthquake_0.7g").params["pga_g"] == 0.7
    assert parse_field("wind_15").params["speed"] == 15.0


def test_the_models_ground_displacement_is_the_simulators():
    """earthquake.pgd_per_pga_s2, which caps how far a ball rolls, is the median peak ground displacement /
    peak acceleration of the validator's records (400 of them; with the reference quake's high-pass, the
    median is 0.0427 s^2 and the quartiles 0.024, 0.077)."""
    from fallrisk_jax.config import load_config

    rng = np.random.default_rng(1)
    ratios = []
    for _ in range(400):
        a = quake_accel(rng, 0.5)
        x = np.cumsum(np.cumsum(a, axis=0), axis=0) * DT ** 2
        ratios.append(np.hypot(x[:, 0], x[:, 1]).max() / (0.5 * 9.81))
    assert load_config().earthquake.pgd_per_pga_s2 == pytest.approx(np.median(ratios), rel=0.1)


def _newmark(acc: np.ndarray, dt: float, yield_acc: float) -> np.ndarray:
    """Largest horizontal excursion ``[R]`` of a Newmark sliding block on ground records ``acc [R, n, 2]``: in
    the ground's frame y'' = -a_g - yield_acc v / |v| while it slides; at rest it starts only where |a_g| >
    ``yield_acc`` (explicit Euler, stopping where the velocity reverses under the threshold). A ball rolling
    against c_rr is ``mobility`` x this block with ``yield_acc = c_rr g``."""
    y, v = np.zeros((len(acc), 2)), np.zeros((len(acc), 2))
    most = np.zeros(len(acc))
    for t in range(acc.shape[1]):
        f = -acc[:, t]
        sp, fa = np.hypot(v[:, 0], v[:, 1]), np.hypot(f[:, 0], f[:, 1])
        sliding = v + (f - yield_acc * v / np.maximum(sp, 1e-12)[:, None]) * dt
        sliding[(np.einsum("ij,ij->i", sliding, v) <= 0) & (fa <= yield_acc)] = 0.0
        starting = f * (np.maximum(fa - yield_acc, 0.0) / np.maximum(fa, 1e-12))[:, None] * dt
        v = np.where((sp > 1e-9)[:, None], sliding, starting)
        y = y + v * dt
        most = np.maximum(most, np.hypot(y[:, 0], y[:, 1]))
    return most


def test_the_newmark_shares_are_the_validators():
    """fields.NEWMARK_SHARE, which sets how far a ball rolls in a quake, is the median Newmark displacement
    over the validator's records (600 of them, and the 1.5 s after them) as a share of pga x pgd_per_pga_s2,
    at each yield ratio r (the block's equation scales with pga, so unit-pga records serve every quake)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.fields import NEWMARK_R, NEWMARK_SHARE

    tau2 = load_config().earthquake.pgd_per_pga_s2
    recs = np.stack([np.vstack([quake_accel(np.random.default_rng(s), 1.0 / 9.81), np.zeros((750, 2))])
                     for s in np.random.SeedSequence(5).spawn(600)])
    for r, share in zip(NEWMARK_R, NEWMARK_SHARE, strict=True):
        assert np.median(_newmark(recs, DT, r)) / tau2 == pytest.approx(share, rel=0.01), r


def test_the_lying_cylinders_roll_table_is_the_validators():
    """fields.ROLL_SURVIVAL, which sets how often a toppled cylinder rolls off, re-measured here: over the
    validator's records (600 at unit pga, seeds as scripts/derive_quake_defaults.py, the 1.5 s watched after
    them), a free body at rest on its support from t0 on moves relative to it by -(u_g(t) - u_g(t0) -
    v_g(t0) (t - t0)), integrated here step by step as y'' = -a_g; the share whose largest excursion in one
    sense along a random axis beats y x pga x pgd_per_pga_s2 is the table's, at every (t0, y), within 0.002.
    Its spread is far from lognormal (half the records roll it the other way): a table, not a median."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.fields import ROLL_SURVIVAL, ROLL_T0, ROLL_Y

    pgd = load_config().earthquake.pgd_per_pga_s2
    recs = np.stack([np.vstack([quake_accel(np.random.default_rng(s), 1.0 / 9.81), np.zeros((750, 2))])
                     for s in np.random.SeedSequence(11).spawn(600)])
    ang = np.random.default_rng(0).uniform(0, 2 * np.pi, 600)
    a_e = recs[:, :, 0] * np.cos(ang)[:, None] + recs[:, :, 1] * np.sin(ang)[:, None]
    for t0, row in zip(ROLL_T0, ROLL_SURVIVAL, strict=True):
        y, v = np.zeros(600), np.zeros(600)
        hi, lo = np.zeros(600), np.zeros(600)
        for a in a_e[:, int(round(t0 / DT)):].T:
            v = v - a * DT
            y = y + v * DT
            hi, lo = np.maximum(hi, y), np.minimum(lo, y)
        z = np.concatenate([hi, -lo]) / pgd
        np.testing.assert_allclose([np.mean(z > q) for q in ROLL_Y], row, atol=2e-3, err_msg=str(t0))
    assert float(np.mean(z > ROLL_Y[0])) < 0.65 and float(np.mean(z > 1.0)) > 0.1


def test_the_simulators_lying_cylinder_rolls_as_a_free_cylinder():
    """A MuJoCo cylinder lying on its side on a large table (condim 3 as every non-ball object in the
    validator: no rolling friction), shaken by the validator's records from rest at t0 = 0 and 1.2 s: its
    largest excursions across its axis (both senses) are 2/3 of the free body's (fields.CYLINDER_MOBILITY,
    lying_roll_off) within 3 % + 3 mm on each of 6 records at 0.5 g, and it does not slide along its axis."""
    from fallrisk_jax.engine.fields import CYLINDER_MOBILITY
    from fallrisk_jax.validate.model import _mujoco

    mj = _mujoco()
    xml = (f'<mujoco><option timestep="{DT}" integrator="implicitfast" cone="elliptic" impratio="3">'
           '<flag multiccd="enable"/></option><default><geom solref="0.004 1" solimp="0.95 0.99 0.001" '
           'condim="3"/></default><worldbody><geom type="box" size="4 4 0.375" pos="0 0 0.375" '
           'friction="0.6 0.005 0.0001"/><body pos="0 0 0.79" quat="0.70710678 0.70710678 0 0"><freejoint/>'
           '<geom type="cylinder" size="0.04 0.1" mass="0.8" friction="0.6 0.005 0.0001" priority="1"/>'
           '</body></worldbody></mujoco>')
    m = mj.MjModel.from_xml_string(xml)
    d = mj.MjData(m)
    g0 = m.opt.gravity.copy()
    far = 0.0
    for k, seed in enumerate(np.random.SeedSequence(4).spawn(6)):
        t0 = 0.0 if k % 2 else 1.2
        acc = np.vstack([quake_accel(np.random.default_rng(seed), 0.5), np.zeros((750, 2))])
        acc = acc[int(round(t0 / DT)):]
        mj.mj_resetData(m, d)
        for _ in range(250):
            mj.mj_step(m, d)
        x0 = d.xipos[1, :2].copy()
        hi, lo = np.zeros(2), np.zeros(2)
        for a in acc:
            m.opt.gravity[0], m.opt.gravity[1] = -a[0], -a[1]
            mj.mj_step(m, d)
            hi, lo = np.maximum(hi, d.xipos[1, :2] - x0), np.minimum(lo, d.xipos[1, :2] - x0)
        m.opt.gravity[:] = g0
        x = np.cumsum(np.cumsum(acc[:, 0]) * DT) * DT  # the axis lies along y: it rolls along x
        ref_hi, ref_lo = CYLINDER_MOBILITY * (-x).max(), CYLINDER_MOBILITY * x.max()
        assert abs(hi[0] - ref_hi) <= 0.03 * ref_hi + 0.003, (k, hi[0], ref_hi)
        assert abs(-lo[0] - ref_lo) <= 0.03 * ref_lo + 0.003, (k, lo[0], ref_lo)
        assert max(hi[1], -lo[1]) < 0.003
        far = max(far, ref_hi, ref_lo)
    assert far > 0.15  # records that roll it far, where the relative bound bites


def test_the_simulators_ball_is_five_sevenths_of_a_newmark_block():
    """A MuJoCo ball (condim 6, rolling friction c_rr r) on a large table, shaken by the validator's quake
    records: its largest excursion equals 5/7 x that of a Newmark sliding block with friction c_rr integrated
    on the same record, within 6 % + 4 mm on each of 8 records at 0.2 g and 0.5 g. The engine's ball is built
    on this (mobility 5/7, rolling resistance as friction). Under the reference quake, whose high-pass took
    most of the old records' displacement, many records move the ball only 1-5 cm, where a few millimetres of
    start-up and contact differ from the block (measured over 24 records at 0.3-0.7 g: within 5 % above 7 cm,
    up to 4.5 mm or 14 % below); the old records (3 cm and more) were within 4 %."""
    from fallrisk_jax.config import load_config

    c_rr = load_config().physics.rolling_resistance
    spec = parse_scene({"furniture": [{"name": "t", "type": "box", "pos": [0, 0], "size": [8, 8, 0.75]}],
                        "objects": [{"name": "ball", "shape": "sphere", "radius": 0.1, "support": "t",
                                     "at": [0, 0]}]})
    refs = []
    for pga in (0.2, 0.5):
        sim = SceneSim(spec, parse_field(f"earthquake_{pga}g"))
        for seed in np.random.SeedSequence(3).spawn(8):
            acc = np.vstack([quake_accel(np.random.default_rng(seed), pga), np.zeros((500, 2))])
            sim._reset()
            x0 = sim.d.xipos[sim.bid[0], :2].copy()
            grav = sim.m.opt.gravity
            most = 0.0
            for a in acc:
                grav[0], grav[1] = -a[0], -a[1]
                sim.mj.mj_step(sim.m, sim.d)
                most = max(most, float(np.hypot(*(sim.d.xipos[sim.bid[0], :2] - x0))))
            grav[:] = sim.gravity0
            ref = 5 / 7 * float(_newmark(acc[None], DT, c_rr * 9.81)[0])
            assert abs(most - ref) <= 0.06 * ref + 0.004, (pga, most, ref)
            refs.append(ref)
    assert max(refs) > 0.1  # records that roll it far, where the relative bound is the one that bites


def test_balls_roll_off_as_in_the_simulator():
    """A 0.1 m ball centred on square tables with edges 0.1-1 m away, at 0.3, 0.5 and 0.7 g: the model's
    p_fall follows the simulator's (40 trials): Spearman over the 15 cases >= 0.9, mean absolute difference
    <= 0.08, no case more than 0.1 below or 0.15 above it. Measured under the reference quake
    (physics-sim.md): model 0.008 0.001 0 0 0 / 0.14 0.01 0.001 0 0 / 0.52 0.07 0.008 0.001 0 against
    0.05 0.025 0 0 0 / 0.175 0.1 0.025 0 0 / 0.425 0.125 0.1 0.025 0 (the model's tail is thin: it rolls a
    ball the median Newmark displacement). With the ground displacement alone as the cap the model erred
    high, with the pulse sum alone it had 0.44 at 1 m and 0.3 g (the old records), and a ball as a box has
    0 everywhere."""
    from scipy.stats import spearmanr

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    edges = [0.1, 0.2, 0.35, 0.6, 1.0]
    spec = parse_scene({"furniture": [{"name": f"t{i}", "type": "box", "pos": [3.0 * i, 0.0],
                                       "size": [2 * s, 2 * s, 0.75]}
                                      for i, s in enumerate(edges)],
                        "objects": [{"name": f"ball_{i}", "shape": "sphere", "radius": 0.1,
                                     "support": f"t{i}", "at": [0, 0]} for i in range(len(edges))]})
    model, sim = [], []
    for pga in (0.3, 0.5, 0.7):
        r = simulate(spec, f"earthquake_{pga}g", trials=40, seed=0, workers=1, progress=False)
        sim += [r[f"ball_{i}"][0] for i in range(len(edges))]
        cfg = load_config(None, {"earthquake.pga_g": pga})
        model += [float(p) for p in score_jit(build_scene(spec, cfg), init_params(cfg), cfg,
                                              ("earthquake",))["earthquake"].p_fall]
    model, sim = np.array(model), np.array(sim)
    assert spearmanr(model, sim)[0] >= 0.9, (model, sim)
    assert np.abs(model - sim).mean() <= 0.08, (model, sim)
    assert (model >= sim - 0.1).all() and (model <= sim + 0.15).all(), (model, sim)
    assert sim[10] >= 0.3 and sim[4] == 0.0  # the simulator: off a 0.1 m edge at 0.7 g; never off 1 m, 0.3 g


@pytest.mark.slow  # 2 x 60 MuJoCo trials of a 9-object scene
@pytest.mark.parametrize("field", ["earthquake_0.5g", "wind_12"])
def test_the_validator_reproduces_the_stored_truth(field):
    """The validator simulates the stored truth's disturbances (physics-sim.md): on oracle_dev scene_00, 60
    trials, every object's Wilson interval overlaps the stored one and no P(fall) differs by more than 0.25.
    Before it followed the note, vase_2 at 0.5 g had 0.883 against the stored 0.515 (measured with 200
    trials per field over 16 scenes: scripts/validate_vs_truth.py, README)."""
    import json

    from fallrisk_jax.scene.spec import load_scene_json

    from .conftest import need_shared

    root = need_shared("oracle_dev")
    truth = json.loads((root / "truth" / "scene_00.json").read_text())["fields"][field]
    r = simulate(load_scene_json(root / "scenes" / "scene_00.json"), field, trials=60, seed=0, workers=1,
                 progress=False)
    for name, (p, lo, hi, _) in r.items():
        t = truth[name]
        assert lo <= t["ci95"][1] and t["ci95"][0] <= hi and abs(p - t["p_fall"]) <= 0.25, (name, p, t)


def test_a_standing_book_topples_beside_itself_and_stays():
    """A standing book (thin along x) with its front overhanging a table's edge by 3 cm, at 0.5 g: the
    simulator topples it nearly always and never drops it (it falls flat beside itself, along its thin
    axis); the engine agrees (a toppled box turns about its pivot side's edge: physics.box_pivot_face).
    Measured (40 trials): sim p_fall 0, p_topple 0.975; engine 0.000 / 0.82 (before, landing along the push
    direction: p_fall 0.29 for such books in the stored truth's rooms, where the simulation has 0)."""
    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import init_params
    from fallrisk_jax.engine.pipeline import score_jit
    from fallrisk_jax.scene.device import build_scene

    spec = parse_scene({"furniture": [table("t", 0.0)],
                        "objects": [{"name": "book", "shape": "box", "size": [0.0275, 0.198, 0.2794],
                                     "support": "t", "at": [0.0, 0.231]}]})
    sim = simulate(spec, "earthquake_0.5g", trials=20, seed=0, workers=1, progress=False)["book"]
    cfg = load_config(None, {"earthquake.pga_g": 0.5})
    r = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, ("earthquake",))["earthquake"]
    assert sim[0] <= 0.1 and sim[3] >= 0.7, sim
    assert float(r.p_fall[0]) <= 0.05 and float(r.p_topple[0]) >= 0.5

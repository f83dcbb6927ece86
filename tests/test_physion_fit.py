"""Physion push field: physical monotonicity and a small held-out run of physion_main."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.fitting import calibrate
from fallrisk_jax.physion.push import SPACE, Perception, PushModel, init_theta

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human" / "physion_towers"
pytestmark = pytest.mark.skipif(not (DATA / "human_by_stim.csv").exists(),
                                reason="needs ../shared/data/human/physion_towers (shared data not present)")


@pytest.fixture(scope="module")
def small():
    from fallrisk_jax.physion.fit import build_batch, physion_config
    from fallrisk_jax.physion.stimuli import load_physion
    stims = load_physion(DATA)[:12]
    cfg = physion_config()
    return stims, cfg, build_batch(stims, cfg)


def test_push_harder_topples_more(small):
    _stims, cfg, scenes = small
    from fallrisk_jax.physion.fit import interface_p_batch
    p = []
    for ms in (0.3, 1.0, 3.0):
        th = SPACE.from_physical({"motion_scale": ms}, base=init_theta(cfg))
        pk = interface_p_batch(th, scenes, cfg)
        p.append(1 - np.prod(1 - pk, axis=1))
    p = np.array(p)
    assert np.all(p[1] >= p[0] - 1e-6) and np.all(p[2] >= p[1] - 1e-6)
    assert p[2].mean() > p[0].mean() + 0.1
    assert np.all((p >= 0) & (p <= 1))


def test_physion_main_small(tmp_path):
    from fallrisk_jax.physion.fit import physion_main
    rc = physion_main([str(DATA), "--folds", "2", "--limit", "12", "--steps", "3", "--method", "adam",
                       "--seed", "1", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "predictions.csv").open()))
    assert len(rows) == 12 and {r["fold"] for r in rows} == {"0", "1"}
    # --seed picks the fold assignment
    assert [int(r["fold"]) for r in rows] == list(calibrate.fold_of([r["stim_name"] for r in rows], 2, 1))
    assert all(0.0 <= float(r["p_model"]) <= 1.0 for r in rows)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["n_stimuli"] == 12
    # the summary's Pearson is that of the written held-out predictions with the human shares
    from fallrisk_jax.physion.stimuli import load_physion
    human = {st.name: st.human_p_yes for st in load_physion(DATA)}
    ref = np.corrcoef([float(r["p_model"]) for r in rows], [human[r["stim_name"]] for r in rows])[0, 1]
    assert s["pearson_human"] == pytest.approx(ref, abs=1e-4)
    assert 0.5 < s["accuracy_human"] <= 1.0
    for f in ("model_vs_human.png", "split_half.png"):
        assert (tmp_path / f).stat().st_size > 1000


def test_impact_speed_sliding_then_rolling():
    from fallrisk_jax.physion.push import impact_speed
    g = 9.81
    assert impact_speed(4.0, 0.0, 1.0) == 4.0 and impact_speed(4.0, 0.3, 0.0) == 4.0
    # sliding phase: v^2 = v0^2 - 2 mu g d
    assert abs(impact_speed(4.0, 0.08, 0.5, g) - np.sqrt(16 - 2 * 0.08 * g * 0.5)) < 1e-9
    # past the rolling point (12 v0^2 / 49 mu g) it rolls on at 5/7 v0, continuously
    d_roll = 12 * 16 / (49 * 0.08 * g)
    assert abs(impact_speed(4.0, 0.08, 10 * d_roll, g) - 20 / 7) < 1e-9
    assert abs(impact_speed(4.0, 0.08, d_roll * (1 - 1e-9), g) - 20 / 7) < 1e-6
    assert impact_speed(4.0, 0.08, 0.3) > impact_speed(4.0, 0.08, 0.6) > impact_speed(2.0, 0.08, 0.6)


def test_push_info_from_data(small):
    from fallrisk_jax.physion.push import approach_distance, push_info, rolling_mu
    stims, _cfg, _scenes = small
    for st in stims:
        pi = push_info(st, len(st.spec.objects))
        v0 = np.linalg.norm(st.push.force) / st.push.probe_mass
        k = int(np.argmax(np.asarray(pi.hit)))
        assert 5 / 7 * v0 - 1e-5 <= float(pi.speed) <= v0 + 1e-5
        assert 0.0 < approach_distance(st, k, np.asarray(pi.direction)) < 1.0  # the ball starts ~1 m out
        assert 0.0 < rolling_mu(st.push) < 1.0
        assert abs(float(pi.hit_z) - st.push.probe_pos[2]) < 1e-6  # blow at the ball's centre height
        assert 0.0 <= float(pi.restitution) <= 1.0


def _quiet(cfg):
    """Engine Params and the perception noise off (leaves below their fitting bounds: tests only), so one node
    is the physics."""
    import jax.numpy as jnp
    params, _ = init_theta(cfg)
    return params, Perception(jnp.float32(-30.0), jnp.float32(-30.0))


def _slip_ode(V, m_k, M, mu1, mu_fl, g=9.81, dt=1e-5):
    """Explicit integration of the block hit (speed V) sliding out under the part above (mass M), float64."""
    V, m_k, M, mu1, mu_fl = (float(x) for x in (V, m_k, M, mu1, mu_fl))
    vb, vu, x_rel, x_u = V, 0.0, 0.0, 0.0
    while vb - vu > 0.0:
        ab = -(mu1 * M + mu_fl * (m_k + M)) * g / m_k
        au = mu1 * g
        x_rel += (vb - vu) * dt
        x_u += vu * dt
        vb += ab * dt
        vu += au * dt
    v = 0.5 * (vb + vu)  # together, braked by the floor
    while v > 0.0:
        x_u += v * dt
        v -= mu_fl * g * dt
    return x_rel, x_u


def test_knock_out_and_roll_off_match_integrated_slip(small):
    """The closed-form slip of the knock-out and the travel behind the sphere's roll-off equal an explicit
    integration of the two bodies' friction-driven motion."""
    import jax
    import jax.numpy as jnp

    from fallrisk_jax.engine.physics import object_mass
    from fallrisk_jax.physion.push import MECHANISMS, mechanism_ratios
    _stims, cfg, scenes = small
    prm, quiet = _quiet(cfg)
    b = 0
    sc = jax.tree_util.tree_map(lambda x: x[b], scenes)
    obj = sc.scene.objects
    mass = object_mass(obj, prm)
    pu = sc.push._replace(rolls=sc.push.rolls.at[2].set(1.0))  # treat the cap (object 2) as a sphere
    ratios = jax.jit(mechanism_ratios, static_argnums=6)
    r = np.asarray(ratios(pu, mass, obj.valid, obj.base_z, prm, quiet, 9.81))[..., 0]
    m = np.asarray(mass)
    e, v, mb = float(pu.restitution), float(pu.speed), float(pu.probe_mass)
    V = (1 + e) * v / (1 / mb + 1 / m[0]) / m[0]
    mu = np.asarray(pu.mu_dyn)
    x_rel, x_u = _slip_ode(V, m[0], m[1:3].sum(), mu[1], mu[0])
    s = np.asarray(pu.s_back)
    knock, roll = MECHANISMS.index("knock_out"), MECHANISMS.index("roll_off")
    assert r[knock, 1] * max(s[1], 1e-3) == pytest.approx(x_rel, rel=1e-3)
    assert r[roll, 2] * max(s[2], 1e-3) == pytest.approx(5 / 7 * x_u, rel=1e-3)
    assert np.all(r[knock, [0, 2]] == 0) and r[roll, 1] == 0  # only at their own interfaces
    # a heavier block hit is knocked out less far
    r2 = np.asarray(ratios(pu, mass * jnp.asarray([2.0] + [1.0] * (m.size - 1)), obj.valid, obj.base_z, prm,
                           quiet, 9.81))[..., 0]
    assert r2[knock, 1] < r[knock, 1]


def test_sphere_cap_on_a_moving_support_is_likelier_to_fall(small):
    stims, cfg, scenes = small
    from fallrisk_jax.physion.fit import interface_p_batch
    th = init_theta(cfg)
    as_sphere = scenes._replace(push=scenes.push._replace(
        rolls=scenes.push.rolls.at[:, 2].set(1.0)))  # 12 stimuli of 3 objects: the cap is object 2
    assert all(len(s.spec.objects) == 3 for s in stims)
    p_cyl = interface_p_batch(th, scenes._replace(push=scenes.push._replace(rolls=scenes.push.rolls * 0)),
                              cfg)
    p_sph = interface_p_batch(th, as_sphere, cfg)
    assert np.all(p_sph[:, 2] >= p_cyl[:, 2] - 1e-6) and (p_sph[:, 2] - p_cyl[:, 2]).max() > 0.01


def test_fitted_leaves_have_finite_gradients(small):
    """Every leaf the CLI fits by default moves the loss, with finite gradients (padding included)."""
    import jax

    from fallrisk_jax.physion.fit import DEFAULT_FIT
    _stims, cfg, scenes, data = _with_data(small)
    model = PushModel(cfg)
    g = jax.jit(jax.grad(lambda th: calibrate.loss_of(model(th, scenes), data)))(init_theta(cfg))
    for n in DEFAULT_FIT:
        part = next(i for i, sp in enumerate(SPACE.spaces) if n in sp.physical)
        v = float(getattr(g[part], SPACE.physical[n][0]))
        assert np.isfinite(v) and abs(v) > 1e-6, n


def _with_data(small):
    from fallrisk_jax.physion.fit import physion_judgments
    stims, cfg, scenes = small
    names = [s.name for s in stims]
    data = calibrate.encode([], physion_judgments(stims), names, {s.name: [o.name for o in s.spec.objects]
                                                                  for s in stims})
    return stims, cfg, scenes, data


def test_loss_gradient_matches_finite_differences(small):
    """jax.test_util.check_grads of the Physion loss over (Params, Perception) at a point inside the
    bounds."""
    import jax
    from jax.test_util import check_grads

    _stims, cfg, scenes, data = _with_data(small)
    model = PushModel(cfg)
    th = SPACE.from_physical({"motion_scale": 1.5, "friction_scale": 0.6, "tau": 0.4}, base=init_theta(cfg))
    check_grads(jax.jit(lambda t: calibrate.loss_of(model(t, scenes), data)), (th,), order=1, modes=("rev",),
                eps=1e-2, atol=2e-3, rtol=2e-2)


def _inside(o, p):
    """Is the point ``p`` (world xy) inside object ``o``'s footprint (turned box or disc)?"""
    import math
    d = np.asarray(p, float) - np.asarray(o.center[:2], float)
    if o.shape == "box":
        c, s_ = math.cos(o.yaw), math.sin(o.yaw)
        x, y = c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1]
        return abs(x) <= 0.5 * o.size[0] and abs(y) <= 0.5 * o.size[1]
    return float(d @ d) <= (0.5 * o.size[0]) ** 2


def _march(o, p, u, step=1e-4):
    """Brute-force exit distance: walk from ``p`` along ``u`` until the point leaves the footprint."""
    t = 0.0
    while _inside(o, np.asarray(p) + (t + step) * np.asarray(u)):
        t += step
    return t


def test_cap_pivot_levers_match_a_marched_footprint(small):
    """The cap (U = itself) pivots at the nearer of its own base edge and its support's, from its COM back and
    forward along the push: push_info's levers equal a brute-force march out of both footprints."""
    from fallrisk_jax.physion.push import push_info
    stims, _, _ = small
    for st in stims:
        objs = st.spec.objects
        n = len(objs)
        pi = push_info(st, n)
        cap, sup = objs[-1], next(o for o in objs if o.name == objs[-1].support)
        u = np.asarray(pi.direction, float)
        c = np.asarray(cap.com[:2], float)
        ref_b = min(_march(cap, c, -u), _march(sup, c, -u))
        ref_f = min(_march(cap, c, u), _march(sup, c, u))
        assert float(pi.d_back[n - 1]) == pytest.approx(ref_b, abs=2e-4)
        assert float(pi.d_fwd[n - 1]) == pytest.approx(ref_f, abs=2e-4)
        assert float(pi.s_back[n - 1]) == pytest.approx(_march(sup, c, -u), abs=2e-4)


def test_rebound_fraction_matches_an_impulse_solve_and_housner():
    """The energy a rocking body carries past upright onto its leading edge equals a direct solve of the
    plastic impact (an impulse at the new pivot that stops it), and Housner's (1 - 3/2 sin^2 a)^2 for a
    centred rectangular block."""
    from fallrisk_jax.physion.push import rebound_fraction
    rng = np.random.default_rng(1)
    for _ in range(20):
        d_b, d_f, h = rng.uniform(0.05, 0.4, 3)
        i_com = rng.uniform(0.2, 1.5) * (d_b * d_f + h * h) / 3  # per unit mass
        # swinging back about the trailing edge (at (-d_b, -h) from the COM) at w = -1 (clockwise: the COM
        # moves forward and down); the leading edge r = (d_f, -h) lands. Unknowns: impulse P (2) and w':
        # v' = v + P, w' = w + r x P / I, and the landed edge stops: v' + w' k x r = 0
        r = np.array([d_f, -h])
        v = np.array([h, -d_b])  # w k x (d_b, h) with w = -1
        A = np.array([[1.0, 0.0, -r[1]], [0.0, 1.0, r[0]], [r[1] / i_com, -r[0] / i_com, 1.0]])
        w_new = np.linalg.solve(A, np.array([-v[0], -v[1], -1.0]))[2]
        rho2_b, rho2_f = i_com + d_b ** 2 + h ** 2, i_com + d_f ** 2 + h ** 2
        assert float(rebound_fraction(d_b, d_f, rho2_b, rho2_f)) == pytest.approx(
            rho2_f * w_new ** 2 / rho2_b, rel=1e-9)
    b, c = 0.1, 0.3  # half-width and half-height
    sin2 = b * b / (b * b + c * c)
    rho2 = 4 / 3 * (b * b + c * c)
    assert float(rebound_fraction(b, b, rho2, rho2)) == pytest.approx((1 - 1.5 * sin2) ** 2, rel=1e-12)


def _rock_ode(a, d, h, rho2, T, g=9.81, dt=1e-6):
    """Explicit integration of a body rocking over its edge (COM lever d, height h, rho2 about the edge) while
    its base accelerates at a toward the COM for T s, from rest; its kinetic energy per unit mass at T."""
    th, w = 0.0, 0.0
    for _ in range(int(np.rint(T / dt))):
        x = -d * np.cos(th) + h * np.sin(th)  # COM relative to the edge (negative: behind it)
        z = d * np.sin(th) + h * np.cos(th)
        w += (a * z + g * x) / rho2 * dt
        th = max(th + w * dt, 0.0)
        w = w if th > 0.0 else max(w, 0.0)
    return 0.5 * rho2 * w * w


def test_cap_rocks_forward_as_an_integrated_rocking_under_the_braking(small):
    """With no rocking back (its static friction ~0), the cap's forward ratio is the energy an explicit
    integration of its rocking gives under the floor's braking (mu_k g for V_c / mu_k g s, V_c from the
    integrated two-body slip) over its forward barrier; only at the cap's own interface; rocking back adds."""
    import jax

    from fallrisk_jax.engine.physics import object_mass
    from fallrisk_jax.physion.push import MECHANISMS, mechanism_ratios
    _stims, cfg, scenes = small
    prm, quiet = _quiet(cfg)
    sc = jax.tree_util.tree_map(lambda x: x[0], scenes)
    obj = sc.scene.objects
    mass = object_mass(obj, prm)
    pu = sc.push._replace(mu_dyn=sc.push.mu_dyn.at[0].set(0.9))  # a floor rough enough to tip the cap
    quiet_cap = pu._replace(mu_chain=pu.mu_chain.at[2].set(1e-6))
    ratios = jax.jit(mechanism_ratios, static_argnums=6)
    fwd = MECHANISMS.index("cap_rock_forward")
    r = np.asarray(ratios(quiet_cap, mass, obj.valid, obj.base_z, prm, quiet, 9.81))[fwd, :, 0]
    m = np.asarray(mass)
    e, v, mb = float(pu.restitution), float(pu.speed), float(pu.probe_mass)
    V = (1 + e) * v / (1 / mb + 1 / m[0]) / m[0]
    mu = np.asarray(pu.mu_dyn)
    g = 9.81
    # common speed after the slip: the part above gains mu1 g for t1 = V / (a_blk + a_up)
    a_blk = g * (mu[1] * m[1:3].sum() + mu[0] * m[:3].sum()) / m[0]
    Vc = mu[1] * g * V / (a_blk + mu[1] * g)
    d, h, rho2 = float(pu.d_fwd[2]), float(pu.h[2]), float(pu.rho2_fwd[2])
    a_br = mu[0] * g
    ke = _rock_ode(a_br, d, h, rho2, Vc / a_br)
    barrier = g * (np.sqrt(d * d + h * h) - h)
    assert ke > 0.05 * barrier  # a real test: the braking does rock it
    assert r[2] == pytest.approx(ke / barrier, rel=0.05)
    assert r[0] == 0 and r[1] == 0  # the cap's own interface only
    r_back = np.asarray(ratios(pu, mass, obj.valid, obj.base_z, prm, quiet, 9.81))[fwd, 2, 0]
    assert r_back >= r[2] - 1e-9


def test_physion_main_needs_a_folder(tmp_path):
    from fallrisk_jax.errors import InputError
    from fallrisk_jax.physion.fit import physion_main
    with pytest.raises(InputError, match="no Physion folder given"):
        physion_main(["--out", str(tmp_path / "o")])
    with pytest.raises(InputError, match="unknown parameter 'gravity'"):
        physion_main([str(DATA), "--fit", "tau,gravity", "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()

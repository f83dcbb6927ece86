"""Properties of the engine over random rooms (hypothesis): finite values and gradients, invariances and
monotonicity.

Every example is padded to ``helpers.SHAPES`` and scored with the default config, so the suite compiles each
entry point once; examples vary only values. Runs are derandomized with bounded example counts (CI-stable).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.fields import get_field
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.physics import barriers, object_geometry
from fallrisk_jax.engine.pipeline import score, score_batch, score_jit, stack_scenes, total_risk
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene

from .helpers import SHAPES
from .strategies import MAX_SHIFT, inside_room, params, props, rooms, separated, transform

CFG = load_config(None)
FIELDS = ("earthquake", "wind")
P0 = init_params(CFG)
KEYS = ("p_fall", "risk_J", "p_topple")


def build(d, cfg=CFG, shapes=SHAPES):
    spec = parse_scene(d)
    return spec, build_scene(spec, cfg, shapes)


def good_room(d) -> tuple:
    """(spec, scene) of a room whose objects are apart and inside the room after any allowed move."""
    spec = parse_scene(d)
    assume(separated(spec) and inside_room(spec))
    return spec, build_scene(spec, CFG, SHAPES)


def as_np(out) -> dict:
    return {f: {k: np.asarray(getattr(r, k), np.float64) for k in KEYS} for f, r in out.items()}


def assert_same(a, b, n, rtol=1e-4, atol=1e-5, what=""):
    for f in a:
        for k in KEYS:
            np.testing.assert_allclose(a[f][k][:n], b[f][k][:n], rtol=rtol, atol=atol,
                                       err_msg=f"{what} {f}.{k}")


@jax.jit
def _grads(p, scene):
    return (jax.grad(total_risk)(p, scene, CFG, FIELDS, "risk_J"),
            jax.grad(total_risk)(p, scene, CFG, FIELDS, "p_fall"))


# ------------------------------------------------------------------------------------------------ finite
@props(30)
@given(d=rooms(), p=params(P0))
def test_risk_and_its_gradients_are_finite_and_in_range(d, p):
    """Objects at edges and corners, 5 mm to 60 cm, frictionless to 1.5, every Params leaf at its bounds."""
    spec, scene = build(d)
    n = len(spec.objects)
    out = as_np(score_jit(scene, p, CFG, FIELDS))
    for f, r in out.items():
        for k in KEYS:
            assert np.all(np.isfinite(r[k])), (f, k, r[k])
        # (float32 sums of the Load's weights may exceed 1 by an ulp)
        assert np.all((r["p_fall"] >= 0) & (r["p_fall"] <= 1 + 1e-6)), (f, r["p_fall"])
        assert np.all((r["p_topple"] >= 0) & (r["p_fall"] + r["p_topple"] <= 1 + 1e-6)), (f, r)
        assert np.all(r["risk_J"] >= 0), (f, r["risk_J"])
        assert np.all(r["p_fall"][n:] == 0) and np.all(r["risk_J"][n:] == 0)  # padding scores nothing
    for g in _grads(p, scene):
        for name, v in g._asdict().items():
            assert np.isfinite(float(v)), (name, float(v))


# ------------------------------------------------------------------------------------------------ invariances
@props(25)
@given(d=rooms(edges=False), dx=st.integers(-MAX_SHIFT, MAX_SHIFT), dy=st.integers(-MAX_SHIFT, MAX_SHIFT),
       turns=st.integers(0, 3))
def test_moving_or_turning_the_room_changes_no_object(d, dx, dy, turns):
    """Whole-voxel translations and quarter turns about z map the voxel lattice and the 16 push directions
    onto themselves, so every field (the wind's exposure rays too) gives every object the same result."""
    assume((dx, dy, turns) != (0, 0, 0))
    spec, scene = good_room(d)
    a = as_np(score_jit(scene, P0, CFG, FIELDS))
    _, moved = build(transform(d, (dx, dy), turns))
    b = as_np(score_jit(moved, P0, CFG, FIELDS))
    assert_same(a, b, len(spec.objects), what=f"shift {dx, dy} turns {turns}")


CFG_DIR = load_config(None, {"wind.direction_deg": 37.0})
CFG_DIR_TURNED = load_config(None, {"wind.direction_deg": 127.0})


@props(5)
@given(d=rooms(edges=False))
def test_turning_the_room_and_a_directed_wind_together_changes_no_object(d):
    """``wind.direction_deg`` (towards which it blows, degrees from +x toward +y) turns with the room."""
    spec, scene = good_room(d)
    a = as_np(score_jit(scene, P0, CFG_DIR, ("wind",)))
    _, turned = build(transform(d, (0, 0), 1))
    b = as_np(score_jit(turned, P0, CFG_DIR_TURNED, ("wind",)))
    assert_same(a, b, len(spec.objects), what="directed wind")


@props(20)
@given(d=rooms(min_objects=2), data=st.data())
def test_reordering_the_objects_permutes_the_results(d, data):
    spec, scene = good_room(d)
    n = len(spec.objects)
    perm = data.draw(st.permutations(range(n)))
    assume(list(perm) != list(range(n)))
    a = as_np(score_jit(scene, P0, CFG, FIELDS))
    d2 = dict(d, objects=[d["objects"][i] for i in perm])
    _, scene2 = build(d2)
    b = as_np(score_jit(scene2, P0, CFG, FIELDS))
    a_perm = {f: {k: v[list(perm)] for k, v in r.items()} for f, r in a.items()}
    assert_same(a_perm, b, n, rtol=1e-5, atol=1e-6, what=f"perm {perm}")


@props(10)
@given(d=rooms())
def test_padding_to_more_objects_changes_nothing(d):
    spec, scene = good_room(d)
    a = as_np(score_jit(scene, P0, CFG, FIELDS))
    _, big = build(d, shapes=SHAPES._replace(K=7, Ns=11, Q=30))
    b = as_np(score_jit(big, P0, CFG, FIELDS))
    assert_same(a, b, len(spec.objects), rtol=1e-5, atol=1e-6, what="padding")
    assert all(np.all(b[f][k][len(spec.objects):] == 0) for f in b for k in KEYS)


@props(2)
@given(d=rooms(), p=params(P0))
def test_jit_equals_no_jit(d, p):
    spec, scene = build(d)
    a = as_np(score_jit(scene, p, CFG, FIELDS))
    with jax.disable_jit():  # op by op, not traced (control flow too), as tests/test_pipeline.py's
        b = as_np(score(scene, p, CFG, FIELDS))
    assert_same(a, b, SHAPES.K, rtol=2e-4, atol=1e-5, what="jit")


@props(4)
@given(ds=st.lists(rooms(), min_size=3, max_size=3), p=params(P0))
def test_a_batch_equals_each_scene_alone(ds, p):
    scenes = [build(d)[1] for d in ds]
    batch = as_np(score_batch(stack_scenes(scenes), p, CFG, FIELDS))
    for i, scene in enumerate(scenes):
        one = as_np(score_jit(scene, p, CFG, FIELDS))
        assert_same({f: {k: v[i] for k, v in r.items()} for f, r in batch.items()}, one, SHAPES.K,
                    rtol=1e-4, atol=1e-6, what=f"scene {i}")


# ----------------------------------------------------------------------------------------------- monotonicity
def noise(p) -> float:
    """Float32 slack of a probability: W and B carry ~1e-6 relative rounding, which the indicator divides by
    tau (``sigmoid(log(W/B) / tau)``, slope <= 1/4): at the smallest tau (1e-3) that is ~1e-3."""
    return 1e-6 + 0.25 * 4e-6 / float(p.tau)


def _with(p, **leaves):
    return p._replace(**{k: jnp.asarray(v, p.log_tau.dtype) for k, v in leaves.items()})


STRENGTH = st.floats(np.log(0.01), np.log(3.0))


@props(25)
@given(d=rooms(), p=params(P0), a=STRENGTH, b=STRENGTH, va=st.floats(np.log(0.1), np.log(60.0)),
       vb=st.floats(np.log(0.1), np.log(60.0)))
def test_a_stronger_quake_or_wind_never_lowers_p_fall(d, p, a, b, va, vb):
    _, scene = build(d)
    lo = as_np(score_jit(scene, _with(p, log_pga_g=min(a, b), log_wind_speed=min(va, vb)), CFG, FIELDS))
    hi = as_np(score_jit(scene, _with(p, log_pga_g=max(a, b), log_wind_speed=max(va, vb)), CFG, FIELDS))
    for f in FIELDS:
        assert np.all(hi[f]["p_fall"] >= lo[f]["p_fall"] - noise(p)), (f, lo[f]["p_fall"], hi[f]["p_fall"])


@jax.jit
def _slide_and_fall(scene, p):
    """Per field: the expected sliding indicator ``E[I_slide]`` (zero through walls) and ``p_fall``."""
    geom = object_geometry(scene, p, CFG.physics.n_directions, CFG.physics.rolling_resistance)
    bar = barriers(geom, CFG.physics.gravity)
    out = {}
    for name in FIELDS:
        load = get_field(name)(scene, geom, p, CFG)
        ratio = jnp.log(jnp.maximum(load.w_slide, 1e-30)) - jnp.log(jnp.maximum(bar.slide, 1e-30))[..., None]
        slide = jax.nn.sigmoid(ratio / p.tau) * (1.0 - geom.wall[..., None])
        out[name] = jnp.sum(load.weight * slide, axis=(1, 2))
    return out, score(scene, p, CFG, FIELDS)


@props(25)
@given(d=rooms(), p=params(P0), a=st.floats(np.log(0.1), np.log(5.0)), b=st.floats(np.log(0.1), np.log(5.0)))
def test_more_friction_never_raises_the_slide_share_or_p_fall(d, p, a, b):
    _, scene = build(d)
    s_lo, r_lo = _slide_and_fall(scene, _with(p, log_friction_scale=min(a, b)))
    s_hi, r_hi = _slide_and_fall(scene, _with(p, log_friction_scale=max(a, b)))
    for f in FIELDS:
        assert np.all(np.asarray(s_hi[f]) <= np.asarray(s_lo[f]) + noise(p)), (f, s_lo[f], s_hi[f])
        assert np.all(np.asarray(r_hi[f].p_fall) <= np.asarray(r_lo[f].p_fall) + noise(p)), f


@props(20)
@given(d=rooms(), grow=st.floats(1.0, 1.6), pga=STRENGTH)
def test_a_larger_table_around_an_object_never_raises_its_quake_p_fall(d, grow, pga):
    """Growing the table about its centre moves every edge away from every object on it (each exit ray gets
    longer), so no object there may get a higher earthquake p_fall.

    (Moving an object toward the centre is NOT monotone: it brings the far edges nearer, and with uniform
    push directions a centred cup can have more ways out within its reach than one near an edge; that
    holds for the paper's hard indicator too.)"""
    on_table = [i for i, o in enumerate(d["objects"]) if o["support"] == "table"]
    assume(on_table)
    p = _with(P0, log_pga_g=pga)
    spec, scene = build(d)
    t = d["furniture"][0]
    big = dict(d, furniture=[dict(t, size=[grow * t["size"][0], grow * t["size"][1]])] + d["furniture"][1:])
    _, scene_big = build(big)
    a = np.asarray(score_jit(scene, p, CFG, ("earthquake",))["earthquake"].p_fall)
    b = np.asarray(score_jit(scene_big, p, CFG, ("earthquake",))["earthquake"].p_fall)
    assert np.all(b[on_table] <= a[on_table] + 1e-6), (a[on_table], b[on_table])

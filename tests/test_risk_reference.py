"""An independent reference for ``risk.evaluate``: the event tree of one disturbance, summed exhaustively.

``risk.py`` documents what it computes: for each push direction and intensity sample of a ``Load`` (with its
probability ``weight``) an object slides off when the sliding work reaches the sliding barrier (never through
a wall), tips when the tipping work reaches the tipping barrier, and a tipped object then leaves its support
when it lands off it (probability ``off_after_tip``) or, while the disturbance goes on shaking it
(``agitation``), rolls off (probability ``roll_off``). Leaving releases ``fall`` joules, toppling in place
``topple``.
``p_fall = E[leaves]``, ``risk_J = E[energy]``, ``p_topple = E[topples in place]``, and the soft indicator
tends to the hard ``1[W >= B]`` as ``tau -> 0``.

The reference below walks that tree in plain Python/numpy (float64), every branch with its probability, and
is compared with ``evaluate`` at a tiny tau where no sample sits near its barrier.
"""
from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.fields import Load, get_field
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.physics import Barriers, Release, barriers, object_geometry, release
from fallrisk_jax.engine.pipeline import score_jit
from fallrisk_jax.engine.risk import evaluate
from fallrisk_jax.scene.device import build_scene
from fallrisk_jax.scene.spec import parse_scene

from .helpers import SHAPES
from .strategies import params, props, rooms

CFG = load_config(None)
FIELDS = ("earthquake", "wind")
P0 = init_params(CFG)
TAU = 1e-4  # ratio mode: |log(W/B)| >= MARGIN x TAU keeps the soft indicator within e^-MARGIN of the hard one
MARGIN = 40.0


def reference(weight, w_slide, w_tip, agitation, b_slide, b_tip, wall, fall, topple, off_after_tip, roll_off):
    """Exhaustive sum over (object, direction, sample, lands-off branch, rolls-off branch): float64 numpy."""
    K, D, S = weight.shape
    agitation = np.asarray(agitation, float)  # [], [K] or [K, D] (the earthquake's per-direction roll-off)
    agitation = np.broadcast_to(agitation[:, None] if agitation.ndim == 1 else agitation, (K, D))
    p_fall, risk, p_topple = np.zeros(K), np.zeros(K), np.zeros(K)
    for k, d, s in itertools.product(range(K), range(D), range(S)):
        slides = (not wall[k, d]) and w_slide[k, d, s] >= b_slide[k, d]
        tips = w_tip[k, d, s] >= b_tip[k, d]
        p_land, p_roll = off_after_tip[k, d], agitation[k, d] * roll_off[k, d]
        for lands_off, rolls_off in itertools.product((False, True), repeat=2):
            p = weight[k, d, s] * (p_land if lands_off else 1 - p_land) \
                * (p_roll if rolls_off else 1 - p_roll)
            leaves = slides or (tips and (lands_off or rolls_off))
            stays_toppled = tips and not leaves
            p_fall[k] += p * leaves
            p_topple[k] += p * stays_toppled
            risk[k] += p * (leaves * fall[k, d] + stays_toppled * topple[k, d])
    return p_fall, risk, p_topple


def _clear(work, barrier, mode, tau):
    """Samples far enough from their barrier that the soft indicator is hard to within e^-MARGIN."""
    if mode == "ratio":
        gap = np.abs(np.log(np.maximum(work, 1e-30)) - np.log(np.maximum(barrier, 1e-30)))
    else:
        gap = np.abs(work - barrier)
    return gap >= MARGIN * tau


# -------------------------------------------------------------------------------------------- synthetic loads
@st.composite
def synthetic(draw, K=3, D=8, S=4):
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    log_u = lambda *shape: np.exp(rng.uniform(-12, 3, shape))  # noqa: E731  joules, 6e-6 .. 20
    weight = rng.uniform(0, 1, (K, D, S))
    weight /= weight.sum(axis=(1, 2), keepdims=True)
    w_slide, w_tip = log_u(K, D, S), log_u(K, D, S)
    w_slide[rng.uniform(size=(K, D, S)) < 0.2] = 0.0  # no work (below a threshold)
    b_slide, b_tip = log_u(K, D), log_u(K, D)
    agitation = draw(st.sampled_from(["scalar", "per-object"]))
    agitation = rng.uniform() if agitation == "scalar" else rng.uniform(0, 1, K)
    return dict(weight=weight, w_slide=w_slide, w_tip=w_tip, agitation=agitation, b_slide=b_slide,
                b_tip=b_tip,
                wall=rng.uniform(size=(K, D)) < 0.3, fall=log_u(K, D), topple=log_u(K, D),
                off_after_tip=rng.uniform(0, 1, (K, D)), roll_off=rng.uniform(0, 1, (K, D)))


class _Walls(NamedTuple):
    """What ``risk.evaluate`` reads of the ``physics.Geometry``: the walls [K, D] and the masses [K]."""

    wall: jax.Array
    mass: jax.Array


def _evaluate(x, tau, mode):
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    load = Load(f32(x["weight"]), f32(x["w_slide"]), f32(x["w_tip"]), f32(x["agitation"]))
    out = evaluate(load, Barriers(f32(x["b_tip"]), f32(x["b_slide"])),
                   Release(f32(x["fall"]), f32(x["topple"]), f32(x["off_after_tip"]), f32(x["roll_off"])),
                   _Walls(jnp.asarray(x["wall"]), jnp.ones(x["wall"].shape[0], jnp.float32)),
                   jnp.asarray(tau, jnp.float32), mode)
    np.testing.assert_array_equal(np.asarray(out.mass_kg), 1.0)  # evaluate reports the geometry's masses
    return [np.asarray(v, np.float64) for v in (out.p_fall, out.risk_J, out.p_topple)]


def _as32(x):
    """The float32 values ``evaluate`` sees (the reference uses the same numbers in float64)."""
    return {k: (np.asarray(v, np.float32).astype(np.float64) if k != "wall" else v) for k, v in x.items()}


@props(40)
@given(x=synthetic(), mode=st.sampled_from(["ratio", "difference"]))
def test_evaluate_equals_the_event_tree_on_synthetic_loads(x, mode):
    x = _as32(x)
    tau = TAU if mode == "ratio" else 1e-9  # "difference": tau in joules
    ok = _clear(x["w_slide"], x["b_slide"][..., None], mode, tau) \
        & _clear(x["w_tip"], x["b_tip"][..., None], mode, tau)
    assume(ok.all())
    ref = reference(**x)
    got = _evaluate(x, tau, mode)
    for name, r, g in zip(("p_fall", "risk_J", "p_topple"), ref, got, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-7, err_msg=f"{mode} {name}")


def test_the_reference_is_the_paper_on_a_one_sample_load():
    """Sanity of the reference itself: one direction, one sample, closed forms by hand."""
    one = lambda v: np.full((1, 1), v)  # noqa: E731
    x = dict(weight=np.ones((1, 1, 1)), w_slide=np.full((1, 1, 1), 2.0), w_tip=np.full((1, 1, 1), 5.0),
             agitation=0.5, b_slide=one(1.0), b_tip=one(3.0), wall=one(False), fall=one(7.0), topple=one(2.0),
             off_after_tip=one(0.25), roll_off=one(0.5))
    assert reference(**x) == (1.0, 7.0, 0.0)  # slides off: leaves whatever the tip does
    x["wall"] = one(True)  # a wall: it only tips; off = 1 - (1 - 0.25)(1 - 0.5 x 0.5) = 0.4375
    p, r, t = reference(**x)
    assert math.isclose(p[0], 0.4375) and math.isclose(t[0], 0.5625)
    assert math.isclose(r[0], 0.4375 * 7.0 + 0.5625 * 2.0)


# ------------------------------------------------------------------------------------------ the fields' loads
@jax.jit
def _parts(scene, p):
    geom = object_geometry(scene, p, CFG.physics.n_directions, CFG.physics.rolling_resistance)
    bar = barriers(geom, CFG.physics.gravity)
    rel = release(geom, CFG.physics.gravity, CFG.risk.length_softness_m)
    return {f: get_field(f)(scene, geom, p, CFG) for f in FIELDS}, bar, rel, geom.wall


@props(15)
@given(d=rooms(), p=params(P0))
def test_the_pipeline_at_tiny_tau_equals_the_event_tree_over_the_fields_loads(d, p):
    """Real earthquake and wind Loads over random rooms and extreme Params: ``score`` at tau -> 0 is the
    exhaustive sum of its disturbances through the hard indicator (objects with a sample at its barrier,
    where the hard indicator jumps, are left out)."""
    p = p._replace(log_tau=jnp.asarray(math.log(TAU), jnp.float32))
    spec = parse_scene(d)
    scene = build_scene(spec, CFG, SHAPES)
    n = len(spec.objects)
    loads, bar, rel, wall = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64) if a.dtype != bool
                                                   else np.asarray(a), _parts(scene, p))
    out = score_jit(scene, p, CFG, FIELDS)
    checked = 0
    for f in FIELDS:
        ld = loads[f]
        x = dict(weight=ld.weight, w_slide=ld.w_slide, w_tip=ld.w_tip, agitation=ld.agitation,
                 b_slide=bar.slide, b_tip=bar.tip, wall=wall, fall=rel.fall, topple=rel.topple,
                 # the landing the field asks for: the earthquake's is along the toppled box's pivot side
                 off_after_tip=rel.off_after_tip_pivot if bool(ld.pivot_landing) else rel.off_after_tip,
                 roll_off=rel.roll_off)
        ref = reference(**x)
        clear = (_clear(ld.w_slide, bar.slide[..., None], "ratio", TAU) | wall[..., None]) \
            & _clear(ld.w_tip, bar.tip[..., None], "ratio", TAU)
        keep = clear.reshape(clear.shape[0], -1).all(axis=1)
        keep[n:] = False
        got = [np.asarray(getattr(out[f], k), np.float64) for k in ("p_fall", "risk_J", "p_topple")]
        for name, r, g in zip(("p_fall", "risk_J", "p_topple"), ref, got, strict=True):
            np.testing.assert_allclose(g[keep], r[keep], rtol=2e-5, atol=1e-6, err_msg=f"{f} {name}")
            assert np.all(g[n:] == 0), f"{f} {name}: padding"
        checked += keep.sum()
    assume(checked > 0)

"""Issue 11 items 4 and 5: stacks fall together (``risk.carry``) and room walls block support edges.

References: hand computations of two- and three-level chains, an event-logic reference in the hard-indicator
limit (the lowest ancestor that leaves carries everything above it to where it lands), vmap vs a loop,
``check_grads`` (float64) through the carry and the whole pipeline, and closed-form wall geometry.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.fields import Load
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.physics import Barriers, Release, object_geometry
from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes, total_risk
from fallrisk_jax.engine.risk import carry, evaluate
from fallrisk_jax.errors import InputError
from fallrisk_jax.report.risk_json import build_report
from fallrisk_jax.scene.device import EMPTY, build_scene, common_shapes, needed_shapes, stack_parents
from fallrisk_jax.scene.spec import parse_scene, rect_polygon
from fallrisk_jax.scene.walls import wall_edges

TABLE = {"name": "t", "type": "table", "pos": [0, 0], "size": [0.8, 0.6], "height": 0.75}


def book_cup(at=0.39, friction=0.4, extra=()):
    """A book near the table's +x edge with a cup on it (and optional more objects)."""
    return {"furniture": [TABLE],
            "objects": [{"name": "book", "shape": "box", "size": [0.24, 0.16, 0.04], "support": "t",
                         "at": [at, 0.0], "friction": friction},
                        {"name": "cup", "shape": "cylinder", "radius": 0.04, "height": 0.1, "support": "book",
                         "at": [0.0, 0.0]}, *extra]}


# ------------------------------------------------------------------------------------ carry, closed form
_carry = jax.jit(carry, static_argnums=7)


def _carry_np(parent, leaves, energy, topples, land, rest_top, mass_g, depth=8):
    out = _carry(jnp.asarray(parent, jnp.int32), *(jnp.asarray(x, jnp.float64) for x in
                                                   (leaves, energy, topples, land, rest_top, mass_g)), depth)
    return [np.asarray(x) for x in out]


def test_two_level_chain_by_hand():
    with jax.enable_x64(True):
        a, b = 0.3, 0.1  # own leave indicators: support, object on it
        e = np.array([2.0, 0.5])
        t = np.array([0.05, 0.2])
        land = np.array([0.0, 0.75])  # the support lands on the floor, the object alone on the table
        rest_top = np.array([0.77, 0.80])
        mg = np.array([10.0, 3.0])
        tot, en, top = _carry_np([EMPTY, 0], [a, b], e, t, land, rest_top, mg)
        np.testing.assert_allclose(tot, [a, 1 - (1 - a) * (1 - b)], rtol=1e-12)
        np.testing.assert_allclose(en, [e[0], a * 3.0 * 0.80 + (1 - a) * e[1]], rtol=1e-12)
        np.testing.assert_allclose(top, [t[0], (1 - a) * t[1]], rtol=1e-12)


def test_three_level_chain_by_hand_in_any_order():
    with jax.enable_x64(True):
        a, b, c = 0.2, 0.3, 0.05  # bottom, middle, top
        L = np.array([0.0, 0.4, 0.75])  # own landing heights
        rt = np.array([0.7, 0.8, 0.9])
        mg = np.array([5.0, 4.0, 2.0])
        e = np.array([1.0, 2.0, 3.0])
        t = np.array([0.1, 0.2, 0.3])
        tot1 = 1 - (1 - a) * (1 - b)
        land1 = (a * L[0] + (1 - a) * b * L[1]) / tot1  # where the middle lands when it leaves
        want_tot = [a, tot1, 1 - (1 - a) * (1 - b) * (1 - c)]
        want_e = [e[0], a * mg[1] * (rt[1] - L[0]) + (1 - a) * e[1],
                  tot1 * mg[2] * (rt[2] - land1) + (1 - tot1) * e[2]]
        want_t = [t[0], (1 - a) * t[1], (1 - tot1) * t[2]]
        for perm in ([0, 1, 2], [2, 0, 1], [1, 2, 0]):  # object order in the table must not matter
            inv = np.argsort(perm)  # position of original object i is inv[i]
            parent = np.array([EMPTY, 0, 1])
            par = [EMPTY if parent[j] == EMPTY else int(inv[parent[j]]) for j in perm]
            got = _carry_np(par, np.array([a, b, c])[perm], e[perm], t[perm], L[perm], rt[perm], mg[perm])
            for g, w in zip(got, (want_tot, want_e, want_t), strict=True):
                np.testing.assert_allclose(g[inv], w, rtol=1e-12)
        # a depth bound too small for the chain leaves the top short of its grandparent
        short = _carry_np([EMPTY, 0, 1], [a, b, c], e, t, L, rt, mg, depth=2)
        assert short[0][2] < want_tot[2] - 1e-3


def test_hard_indicators_equal_the_event_logic():
    """Per sample, 0/1 indicators: the object leaves iff it or an ancestor does, and lands where the lowest
    leaving ancestor (the carrier) lands; its energy is its weight times its drop to there."""
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for _ in range(20):
            K, S = 6, 7
            parent = np.full(K, EMPTY)
            for k in range(1, K):  # a random forest: each object on an earlier one or on furniture
                parent[k] = rng.integers(-1, k)
            perm = rng.permutation(K)
            inv = np.argsort(perm)
            par = np.array([EMPTY if parent[j] == EMPTY else inv[parent[j]] for j in perm])
            own = (rng.uniform(size=(K, S)) < 0.3).astype(float)
            land = rng.uniform(0, 0.7, (K, S))
            e = rng.uniform(0, 1, (K, S))
            t = (rng.uniform(size=(K, S)) < 0.2) * (1 - own)
            rt = rng.uniform(0.8, 1.5, K)
            mg = rng.uniform(1, 10, K)
            got = _carry_np(par, own[perm], e[perm], t[perm], land[perm], rt[perm], mg[perm])
            for k in range(K):
                for s in range(S):
                    chain, j = [], parent[k]
                    while j != EMPTY:
                        chain.append(j)
                        j = parent[j]
                    carrier = next((j for j in reversed(chain) if own[j, s]), None)  # the lowest one
                    if carrier is None:
                        want = (own[k, s], e[k, s], t[k, s])
                    else:
                        want = (1.0, mg[k] * max(rt[k] - land[carrier, s], 0.0), 0.0)
                    np.testing.assert_allclose([g[inv[k], s] for g in got], want, rtol=1e-9, atol=1e-12)


def test_carry_vmaps_like_a_loop_and_has_finite_gradients():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        B, K, S = 3, 4, 5
        parent = jnp.asarray(np.tile([EMPTY, 0, 1, EMPTY], (B, 1)), jnp.int32)
        x = [jnp.asarray(rng.uniform(0.01, 0.9, (B, K, S))) for _ in range(4)]
        rt, mg = jnp.asarray(rng.uniform(0.8, 1, (B, K))), jnp.asarray(rng.uniform(1, 5, (B, K)))
        f = jax.jit(jax.vmap(lambda p, a, b, c, d, r, m: carry(p, a, b, c, d, r, m, 8)))
        batched = f(parent, *x, rt, mg)
        for i in range(B):
            one = _carry(parent[i], *(v[i] for v in x), rt[i], mg[i], 8)
            for u, v in zip(batched, one, strict=True):
                np.testing.assert_allclose(np.asarray(u[i]), np.asarray(v), rtol=1e-12)
        g = jax.jit(lambda a, b, c, d: sum(jnp.sum(y) for y in carry(parent[0], a, b, c, d, rt[0], mg[0], 8)))
        check_grads(g, tuple(v[0] for v in x), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-4)


class _Geom(NamedTuple):
    """What ``risk.evaluate`` reads of the ``physics.Geometry`` with a stack."""

    wall: jax.Array
    mass: jax.Array
    z_com: jax.Array
    rest_h: jax.Array
    drop_z: jax.Array


def test_evaluate_common_samples_vs_independent_hits():
    """``Load.common``: per sample (the support's fall in the very sample that carries) vs on the expectations
    (independent hits); a traced flag selects the same numbers."""
    K, D, S = 2, 2, 1
    # the support leaves only in direction 0, the object on it only in direction 1: per sample they never
    # coincide, so p = 1/2 + 1/2; as independent events 1 - (1 - 1/2)(1 - 1/2) = 3/4
    big, small = jnp.full((K, D, S), 1e3), jnp.full((K, D, S), 1e-3)
    w_slide = jnp.where(jnp.asarray([[[1.0], [0.0]], [[0.0], [1.0]]]) > 0, big, small)
    weight = jnp.full((K, D, S), 0.5)
    bar = Barriers(jnp.full((K, D), 1e6), jnp.ones((K, D)))
    rel = Release(jnp.ones((K, D)), jnp.zeros((K, D)), jnp.zeros((K, D)), jnp.zeros((K, D)))
    geom = _Geom(jnp.zeros((K, D), bool), jnp.ones(K), jnp.asarray([0.77, 0.85]), jnp.asarray([0.02, 0.04]),
                 jnp.zeros((K, D)))
    parent = jnp.asarray([EMPTY, 0], jnp.int32)
    out = {}
    ev = jax.jit(lambda load: evaluate(load, bar, rel, geom, jnp.asarray(0.01), "ratio", None, parent))
    for common in (True, False, jnp.asarray(True), jnp.asarray(False)):
        out[str(common)] = ev(Load(weight, w_slide, jnp.zeros((K, D, S)), 0.0, common))
    np.testing.assert_allclose(out["True"].p_fall, [0.5, 1.0], atol=1e-5)
    np.testing.assert_allclose(out["False"].p_fall, [0.5, 0.75], atol=1e-5)
    np.testing.assert_allclose(out["True"].p_fall_own, [0.5, 0.5], atol=1e-5)
    for k in ("True", "False"):
        for a, b in zip(out[k], out[str(jnp.asarray(k == "True"))], strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)


# ------------------------------------------------------------------------------------ the engine on stacks
def test_support_graph_and_depth_bound():
    cfg = load_config()
    tower = [{"name": f"b{i}", "shape": "box", "size": [0.2, 0.2, 0.02], "support": f"b{i - 1}" if i else "t",
              "at": [0, 0]} for i in range(9)]
    spec = parse_scene({"furniture": [TABLE], "objects": tower[::-1]})  # listed top first
    with pytest.raises(InputError, match="risk.max_stack_depth"):
        stack_parents(spec, cfg)
    names = [o.name for o in spec.objects]
    parents = stack_parents(spec, load_config(overrides={"risk.max_stack_depth": 9}))
    want = [f"b{i - 1}" for i in range(8, 0, -1)] + [None]
    assert [names[p] if p != EMPTY else None for p in parents] == want
    assert stack_parents(parse_scene(book_cup()), cfg) == [EMPTY, 0]


FIELDS = ("earthquake", "wind")
_geometry = jax.jit(object_geometry, static_argnums=2)


@pytest.fixture(scope="module")
def stacks():
    """Two scenes padded alike (one compile): a cup on a book; a box on a cup on a book (three levels)."""
    cfg = load_config(overrides={"earthquake.pga_g": 0.7})
    specs = [parse_scene(book_cup()),
             parse_scene(book_cup(0.37, 0.35, [{"name": "top", "shape": "box", "size": [0.05, 0.05, 0.05],
                                                "support": "cup", "at": [0, 0]}]))]
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
    scenes = [build_scene(s, cfg, shapes) for s in specs]
    params = init_params(cfg)
    return cfg, specs, scenes, params, score_batch(stack_scenes(scenes), params, cfg, FIELDS)


def test_cup_on_a_book_falls_with_it_and_releases_its_drop(stacks):
    cfg, specs, scenes, params, batch = stacks
    spec, scene = specs[0], scenes[0]
    out = {f: type(r)(*(x[0] for x in r)) for f, r in batch.items()}
    q = out["earthquake"]
    p_book, p_cup = float(q.p_fall[0]), float(q.p_fall[1])
    assert p_book > 0.02  # the book at the edge can go
    assert float(q.p_fall_own[1]) < 1e-3 < p_book  # centred on the book, the cup alone does not
    assert p_cup >= p_book * (1 - 1e-5) and p_cup >= float(q.p_fall_own[1])
    # the book lands on the floor beyond the edge: the cup's COM falls from its height to its resting height
    geom = _geometry(scene, params, cfg.physics.n_directions)
    drop = float(geom.z_com[1] - geom.rest_h[1])
    assert float(q.risk_J[1]) >= p_book * float(geom.mass[1]) * cfg.physics.gravity * drop * (1 - 1e-4)
    for f in ("earthquake", "wind"):
        np.testing.assert_allclose(out[f].p_fall[0], out[f].p_fall_own[0], rtol=1e-6)  # the book: no stack
    rep = build_report(spec, out, params, cfg)
    o = {x["id"]: x for x in rep["objects"]}
    assert o["cup"]["carried_by"] == "book" and o["book"]["carried_by"] is None
    assert set(o["cup"]["p_fall_own"]) == {"earthquake", "wind"}
    assert o["cup"]["p_fall"]["earthquake"] >= o["cup"]["p_fall_own"]["earthquake"]


def test_batch_equals_one_by_one_and_gradients_are_finite_differences(stacks):
    cfg, specs, scenes, params, batch = stacks
    for b, sc in enumerate(scenes):
        one = score_jit(sc, params, cfg, FIELDS)
        for f in one:
            for u, v in zip(batch[f], one[f], strict=True):
                np.testing.assert_allclose(np.asarray(u[b]), np.asarray(v), rtol=2e-5, atol=1e-7)
    top = batch["earthquake"]
    assert float(top.p_fall[1, 2]) >= float(top.p_fall[1, 0]) * (1 - 1e-5) > 0  # three levels: the top too
    with jax.enable_x64(True):
        sc = build_scene(specs[1], cfg, dtype=jnp.float64)
        p = init_params(cfg, dtype=jnp.float64)
        # the carry is the same code for every field with common samples: the earthquake's gradients, of the
        # probabilities and the energies at once (one compile)
        f = jax.jit(lambda prm: total_risk(prm, sc, cfg, ("earthquake",), "risk_J")
                    + total_risk(prm, sc, cfg, ("earthquake",), "p_fall"))
        g = jax.grad(f)(p)
        assert all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))
        assert abs(float(g.log_friction_scale)) > 0 and abs(float(g.log_mass_scale)) > 0
        check_grads(f, (p,), order=1, modes=("rev",), eps=1e-5, atol=1e-6, rtol=1e-3)


# ------------------------------------------------------------------------------------------ walls
def test_wall_edges_closed_form():
    room = (4.0, 3.0)
    # a counter 0.6 deep, its back 1 cm from the +y wall (y = 1.5): only its +y edge (index 2) is a wall
    poly = rect_polygon(0.5, 1.5 - 0.31, 1.2, 0.6, 0.0)
    assert wall_edges(poly, room, 0.05).tolist() == [False, False, True, False]
    assert not wall_edges(poly, room, 0.005).any()  # 1 cm gap > 5 mm
    # turned 90 deg and pushed into the -x corner: its edges facing -x and -y are walls
    corner = rect_polygon(-2.0 + 0.3, -1.5 + 0.6, 1.2, 0.6, np.pi / 2)
    got = wall_edges(corner, room, 0.05)
    n = np.array([[b[1] - a[1], a[0] - b[0]] for a, b in zip(corner, np.roll(corner, -1, 0), strict=True)])
    facing = {tuple(np.round(v / np.hypot(*v)).astype(int)) for v in n[got]}
    assert facing == {(-1, 0), (0, -1)}
    # a table 10 cm from every wall: none; an edge shorter than the wall gap but not facing it: none
    assert not wall_edges(rect_polygon(0, 0, 3.8, 2.8, 0.0), room, 0.05).any()
    assert not wall_edges(rect_polygon(0, 0, 0.5, 0.5, np.pi / 4), room, 0.05).any()


def counter_scene(walls, gap=0.01, extra_objects=()):
    """A counter whose back is ``gap`` from the +y wall of a 4 x 4 m room, a bottle at its back edge."""
    return {"room": {"size": [4.0, 4.0], "walls": walls},
            "furniture": [{"name": "c", "type": "box", "pos": [0, 2.0 - 0.3 - gap], "size": [1.2, 0.6, 0.9]}],
            "objects": [{"name": "bottle", "shape": "cylinder", "radius": 0.03, "height": 0.3, "support": "c",
                         "at": [0, 0.27]}, *extra_objects]}


def test_a_wall_blocks_the_exits_toward_it():
    cfg = load_config(overrides={"earthquake.pga_g": 0.5})
    specs = {"wall": parse_scene(counter_scene(True)), "no_walls": parse_scene(counter_scene(False)),
             "away": parse_scene(counter_scene(True, gap=0.3))}
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs.values()])
    scenes = {k: build_scene(s, cfg, shapes) for k, s in specs.items()}
    params = init_params(cfg)
    u = np.asarray(_geometry(scenes["wall"], params, cfg.physics.n_directions).wall[0])
    D = cfg.physics.n_directions
    ang = np.arange(D) * 360.0 / D
    assert u[np.abs(ang - 90) < 45].all() and not u[np.abs(ang - 90) > 90].any()  # toward +y only
    assert not np.asarray(_geometry(scenes["away"], params, D).wall[0]).any()
    # the config switch stands walls at every room size when the scene does not say
    on = build_scene(parse_scene({**counter_scene(True), "room": {"size": [4.0, 4.0]}}),
                     load_config(overrides={"physics.room_walls": True}), shapes)
    np.testing.assert_array_equal(np.asarray(on.surfaces.blocked),
                                  np.asarray(scenes["wall"].surfaces.blocked))
    out = score_batch(stack_scenes(list(scenes.values())), params, cfg, FIELDS)
    p = {k: {f: float(out[f].p_fall[b, 0]) for f in FIELDS} for b, k in enumerate(scenes)}
    for f in FIELDS:
        assert p["wall"][f] < 0.8 * p["no_walls"][f], (f, p)
        assert p["wall"][f] < 0.8 * p["away"][f], (f, p)
        assert p["away"][f] == pytest.approx(p["no_walls"][f], abs=0.02)


def test_room_walls_must_be_a_bool():
    with pytest.raises(InputError, match="room.walls"):
        parse_scene(counter_scene("yes"))
    assert parse_scene(counter_scene(True)).room_walls is True
    assert parse_scene({"room": {"size": [3, 3]}}).room_walls is None

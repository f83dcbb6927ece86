"""Soft shortest paths: checks against exact references (scipy Dijkstra, exact path counting), closed forms
and finite differences, on small grids."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from fallrisk_jax.human import paths as P

# The grid helpers the checks call on concrete arrays, jitted: run eagerly, each of their ~30-120 ops compiled
# on its own for every grid shape and dtype (direction_costs, stratified_sources, the field normalisation,
# the half-trip sums' wrapper); jitted they are one program a shape, the same ops on the same values. Where
# eager evaluation is what a test checks (``test_vmap_equals_loop_and_jit_equals_nojit``'s ``disable_jit``)
# it stays eager; ``P.soft_distances`` stays eager too (jitted, it would compile its solver again instead of
# calling the jitted ``soft_distances_from_costs`` program of that shape).
direction_costs = jax.jit(P.direction_costs)
field_from_flows = jax.jit(P._field_from_flows)
half_trip_sums = jax.jit(P._half_trip_sums, static_argnames=("tol", "lin_rtol"))
stratified_sources = jax.jit(P.stratified_sources, static_argnums=2)


def _room(X=12, Y=14):
    walk = np.ones((X, Y), bool)
    walk[3:6, 4:9] = False          # a table
    walk[8:10, 2:4] = False         # a box
    return walk


def _graph(walk, cost):
    c = np.asarray(direction_costs(jnp.asarray(walk), jnp.asarray(cost, jnp.float32)), np.float64)
    X, Y = walk.shape
    rows, cols, w = [], [], []
    for k, (dx, dy) in enumerate(P.OFFSETS):
        vx, vy = np.nonzero(c[k] < P.BIG / 2)
        rows.append((vx - dx) * Y + vy - dy)
        cols.append(vx * Y + vy)
        w.append(c[k][vx, vy])
    N = X * Y
    return sp.csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))


def _tie_averaged_visits(walk):
    """Exact tie-averaged all-pairs visitation: n_st(v) = sigma_sv sigma_vt / sigma_st on the shortest-path
    DAG."""
    G = _graph(walk, np.ones(walk.shape))
    cells = np.flatnonzero(walk.reshape(-1))
    D = dijkstra(G)[np.ix_(cells, cells)]
    Gs = G[cells][:, cells].tocoo()
    n = len(cells)
    sigma = np.zeros((n, n))
    for s in range(n):
        order = np.argsort(D[s])
        sig = np.zeros(n)
        sig[s] = 1.0
        pred = [[] for _ in range(n)]
        for u, v, w in zip(Gs.row, Gs.col, Gs.data, strict=True):
            if abs(D[s, u] + w - D[s, v]) < 1e-9:
                pred[v].append(u)
        for v in order:
            if v != s:
                sig[v] = sum(sig[u] for u in pred[v])
        sigma[s] = sig
    visits = np.zeros(n)
    for s in range(n):
        on = np.abs(D[s][:, None] + D[:, :] - D[s][None, :]) < 1e-9        # [v, t]: v on a shortest s->t path
        visits += np.sum(np.where(on, sigma[s][:, None] * sigma / sigma[s][None, :], 0.0), axis=1)
    out = np.zeros(walk.size)
    out[cells] = visits / n ** 2
    return out.reshape(walk.shape)


def _all_sources(walk):
    return np.argwhere(walk)


def test_soft_distances_approach_dijkstra_from_below():
    walk = _room()
    cost = np.ones(walk.shape, np.float32)
    cost[0:3, :] = 2.0
    src = np.array([[0, 0], [11, 13], [6, 2]])
    V = np.asarray(P.soft_distances(P.FloorGrid(jnp.asarray(walk), jnp.asarray(cost), 0.1), src, 0.02))
    D = dijkstra(_graph(walk, cost), indices=src[:, 0] * walk.shape[1] + src[:, 1]).reshape(V.shape)
    m = np.isfinite(D)
    assert np.all(V[m] <= D[m] + 1e-3)                 # soft-min is a lower bound (path entropy)
    assert np.max(D[m] - V[m]) < 0.5                   # and close at low T
    assert np.all(V[~m] > P.BIG / 2)                   # obstacles / unreachable stay blocked


def test_low_temperature_matches_tie_averaged_exact_visits():
    walk = _room()
    ref = _tie_averaged_visits(walk)
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    lam, inflow, V, g = P.edge_flows(direction_costs(grid.walk, grid.cost), _all_sources(walk), 0.03)
    soft = np.asarray(lam.sum(0)) / float(g.sum())
    corr = np.corrcoef(soft[walk], ref[walk])[0, 1]
    assert corr >= 0.99, corr
    # totals: mean cells per trip agree
    assert abs(soft.sum() - ref.sum()) / ref.sum() < 0.02


def test_flows_equal_gradient_and_closed_form():
    walk = _room(8, 9)
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    c = direction_costs(grid.walk, grid.cost)
    T = 0.2
    src = _all_sources(walk)
    lam, inflow, V, g = P.edge_flows(c, src, T)
    # gradient of the summed soft distances w.r.t. per-direction costs = expected step counts
    grad = jax.grad(lambda cc: jnp.sum(jnp.where(g > 0, P.soft_distances_from_costs(cc, src, T), 0.0)))(c)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(inflow.sum(0)), rtol=2e-3, atol=2e-4)
    # closed form n_st(v) = exp((V_s(t) - V_s(v) - V_t(v)) / T)
    Vn = np.asarray(V, np.float64)[:, walk]              # [s, v] (sources = all walkable cells, same order)
    n = np.exp((Vn[:, None, :].transpose(0, 2, 1) * 0 + Vn[:, :, None] - Vn[:, None, :] - Vn.T[None, :, :])
               / T)
    # n[s, t, v] = exp((V_s(t) - V_s(v) - V_t(v)) / T)
    closed = n.sum(axis=(0, 1))
    np.testing.assert_allclose(np.asarray(lam.sum(0))[walk], closed, rtol=3e-3)
    # symmetric costs: soft distances are symmetric
    np.testing.assert_allclose(Vn, Vn.T, atol=2e-3)


def test_symmetric_totals_and_directions():
    walk = _room()
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    f = P.primary_field(grid, jax.random.PRNGKey(0), T=0.1, n_sources=16, chunk=8)
    d = np.asarray(f.directions)
    on = np.asarray(f.visits) > 0
    np.testing.assert_allclose(d[on].sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(d[..., :4], d[..., 4:], atol=1e-6)
    assert np.all(np.asarray(f.visits)[~walk] == 0)
    # a long horizontal corridor: walking direction is along x
    n = 20
    corr = np.zeros((n, 5), bool)
    corr[:, 2] = True
    lam, inflow, _, g = P.edge_flows(direction_costs(jnp.asarray(corr), jnp.ones(corr.shape)),
                                     np.argwhere(corr), 0.05)
    fc = field_from_flows(lam.sum(0), inflow.sum(0), g.sum())
    np.testing.assert_allclose(np.asarray(fc.directions)[5:15, 2, 0], 0.5, atol=1e-4)
    # visits per trip in a corridor of n cells: mean |s - t| + 1 over all pairs = (n^2 - 1) / (3 n) + 1
    assert abs(float(fc.visits.sum()) - ((n * n - 1) / (3 * n) + 1)) < 1e-2


def test_doorway_and_convex_corners_visited_more():
    X, Y = 30, 16
    walk = np.ones((X, Y), bool)
    walk[15, :] = False
    walk[15, 7:9] = True                 # doorway between two rooms
    walk[5:9, 5:10] = False              # a table in room 1
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    lam, _, _, g = P.edge_flows(direction_costs(grid.walk, grid.cost), np.argwhere(walk), 0.1)
    v = np.asarray(lam.sum(0)) / float(g.sum())
    open_space = np.median(v[walk])
    door = v[15, 7:9].mean()
    table_corners = np.mean([v[4, 4], v[4, 10], v[9, 4], v[9, 10]])       # diagonal to the convex corners
    room_corners = np.mean([v[0, 0], v[0, Y - 1], v[29, 0], v[29, Y - 1], v[14, 0], v[16, Y - 1]])
    assert door > 3 * open_space
    assert table_corners > open_space > room_corners
    assert door > table_corners


def test_disconnected_parts_paths_stay_within_part():
    walk = np.ones((10, 10), bool)
    walk[:, 5] = False
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape), 0.1)
    lam, _, V, g = P.edge_flows(direction_costs(grid.walk, grid.cost), np.array([[2, 2]]), 0.1)
    assert np.all(np.asarray(lam)[0][:, 6:] == 0)
    assert np.all(np.asarray(g)[0][:, 6:] == 0) and np.all(np.asarray(V)[0][:, 6:] > P.BIG / 2)
    lam, _, _, g = P.edge_flows(direction_costs(grid.walk, grid.cost), np.array([[2, 2], [7, 7]]), 0.1)
    assert (np.isfinite(np.asarray(lam)).all() and float(lam[1][:, 6:].sum()) > 0
            and float(lam[1][:, :5].sum()) == 0)


def _fd_setup():
    walk = np.ones((6, 7), bool)
    walk[2:4, 2:4] = False
    src = np.array([[0, 0], [5, 6]])
    return walk, src


def test_gradients_wrt_T_and_cost_scale_match_finite_differences():
    walk, src = _fd_setup()
    with jax.enable_x64(True):
        base = jnp.asarray(np.linspace(1.0, 1.5, walk.size).reshape(walk.shape))
        wv = jnp.sin(jnp.arange(walk.size) * 0.7).reshape(walk.shape)

        @jax.jit
        def fn(T, a):
            c = P.direction_costs(jnp.asarray(walk), base * a)
            V = P.soft_distances_from_costs(c, src, T, tol=1e-12)
            dist = jnp.sum(jnp.where(V < P.BIG / 2, V, 0.0) * wv)
            lam, inflow, _, _ = P.edge_flows(c, src, T, tol=1e-12)
            field = jnp.sum(lam.sum(0) * wv) + jnp.sum(inflow[:, 1] * wv)
            return jnp.stack([dist, field])

        T0, a0 = jnp.float64(0.2), jnp.float64(1.1)
        jT, ja = jax.jit(jax.jacrev(fn, argnums=(0, 1)))(T0, a0)
        h = 1e-5
        fdT = (fn(T0 + h, a0) - fn(T0 - h, a0)) / (2 * h)
        fda = (fn(T0, a0 + h) - fn(T0, a0 - h)) / (2 * h)
        assert np.all(np.isfinite(np.asarray(jT))) and np.all(np.isfinite(np.asarray(ja)))
        assert np.all(np.abs(np.asarray(jT)) > 1e-3)      # the check is not vacuous
        np.testing.assert_allclose(np.asarray(jT), np.asarray(fdT), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(np.asarray(ja), np.asarray(fda), rtol=1e-4, atol=1e-6)


def test_T_scaling_identity():
    # V_T(c) = T * V_1(c / T)
    walk, src = _fd_setup()
    c = direction_costs(jnp.asarray(walk), jnp.ones(walk.shape))
    V1 = P.soft_distances_from_costs(c, src, 0.25)
    V2 = 0.25 * P.soft_distances_from_costs(c / 0.25, src, 1.0)
    m = np.asarray(V1) < P.BIG / 2
    np.testing.assert_allclose(np.asarray(V1)[m], np.asarray(V2)[m], rtol=1e-4, atol=1e-4)


def test_vmap_equals_loop_and_jit_equals_nojit():
    walk, _ = _fd_setup()
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    src = jnp.asarray(np.argwhere(walk)[::5])
    one = jax.jit(lambda s: P.soft_distances(grid, s[None], 0.1)[0])
    vm = jax.jit(jax.vmap(one))(src)
    loop = jnp.stack([one(s) for s in src])
    batch = P.soft_distances(grid, src, 0.1)
    np.testing.assert_allclose(np.asarray(vm), np.asarray(loop), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(np.asarray(batch), np.asarray(loop), rtol=1e-5, atol=1e-3)
    tiny = np.ones((4, 3), bool)
    tiny[1, 1] = False
    c = direction_costs(jnp.asarray(tiny), jnp.ones(tiny.shape))
    s = np.array([[0, 0], [3, 2]])
    jitted = P.edge_flows(c, s, 0.1)
    with jax.disable_jit():
        eager = P.edge_flows(c, s, 0.1)
    for a, b in zip(jitted, eager, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)


def test_estimators_agree_with_all_pairs():
    walk = _room()
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    lam, _, _, g = P.edge_flows(direction_costs(grid.walk, grid.cost), _all_sources(walk), 0.1)
    full = np.asarray(lam.sum(0)) / float(g.sum())
    fs = P.primary_field(grid, jax.random.PRNGKey(0), T=0.1, n_sources=16, chunk=8)
    fp = P.primary_field(grid, jax.random.PRNGKey(0), T=0.1, estimator="pairs", n_pairs=200, chunk=50)
    assert np.corrcoef(np.asarray(fs.visits)[walk], full[walk])[0, 1] > 0.8
    assert np.corrcoef(np.asarray(fp.visits)[walk], full[walk])[0, 1] > 0.6
    assert abs(float(fs.visits.sum()) - full.sum()) / full.sum() < 0.1
    with pytest.raises(ValueError):
        P.primary_field(grid, jax.random.PRNGKey(0), estimator="nope")


def test_half_trip_estimator_over_all_sources_is_the_all_pairs_field():
    # every walkable cell a source (weight 1): the half-trip weighting 2 V_s(v) / V_s(t) sums back to the
    # plain all-pairs field (its only bias is -T log n_st(v) / V_st, tiny at T = 0.1); dropping the factor 2,
    # the s -> s trips or the endpoint swap would change the totals, a one-sided weighting the shape
    walk = _room()
    grid = P.FloorGrid(jnp.asarray(walk), jnp.ones(walk.shape, jnp.float32), 0.1)
    c = direction_costs(grid.walk, grid.cost)
    src = _all_sources(walk)
    lam, inflow, _, g = P.edge_flows(c, src, 0.1)
    full = field_from_flows(lam.sum(0), inflow.sum(0), g.sum())
    vs, fs, n = half_trip_sums(c, jnp.asarray(src), jnp.ones(len(src)), 0.1, tol=1e-4, lin_rtol=2e-6)
    half = field_from_flows(vs, fs, n)
    a, b = np.asarray(half.visits)[walk], np.asarray(full.visits)[walk]
    assert abs(float(n) - float(g.sum())) < 0.5
    assert np.corrcoef(a, b)[0, 1] > 0.9999
    assert abs(a.sum() / b.sum() - 1) < 0.01                 # short trips here: the bias is largest (0.4%)
    np.testing.assert_allclose(a, b, rtol=0.015)
    np.testing.assert_allclose(np.asarray(half.directions)[walk], np.asarray(full.directions)[walk],
                               atol=2e-3)


def test_device_hard_distances_equal_scipy_dijkstra():
    # the min-plus raster sweeps are exact: random grids with obstacles and random cell costs
    rng = np.random.default_rng(7)
    for X, Y, p in ((17, 23, 0.25), (30, 12, 0.35)):
        walk = rng.random((X, Y)) > p
        cost = (1.0 + rng.random((X, Y))).astype(np.float32)
        src = np.argwhere(walk)[rng.choice(int(walk.sum()), 6, replace=False)]
        c = direction_costs(jnp.asarray(walk), jnp.asarray(cost))
        D = np.asarray(jax.jit(P.hard_distances)(c, src))
        ref = dijkstra(P.grid_graph(c), indices=src[:, 0] * Y + src[:, 1]).reshape(D.shape)
        m = np.isfinite(ref)
        assert (~m).any() and m.sum() > 100                     # some cells are cut off: not vacuous
        np.testing.assert_allclose(D[m], ref[m], rtol=1e-6, atol=1e-5)
        assert np.all(D[~m] >= P.BIG / 2)


def test_jitted_field_has_no_host_callback_and_vmaps_over_rooms():
    rooms = []
    for shift in range(3):                                      # three rooms, one shape (a batch)
        walk = np.zeros((14, 16), bool)
        walk[1:-1, 1:-1] = True
        walk[4 + shift:7 + shift, 5:10 - shift] = False
        rooms.append(walk)
    walks = jnp.asarray(np.stack(rooms))
    costs = jnp.ones(walks.shape, jnp.float32)
    key = jax.random.PRNGKey(3)

    def field(w, c):
        return P.primary_field(P.FloorGrid(w, c, 0.1), key, T=0.1, n_sources=8, chunk=8).visits

    jaxpr = str(jax.make_jaxpr(jax.vmap(field))(walks, costs))
    assert "callback" not in jaxpr and "while" in jaxpr
    batch = np.asarray(jax.jit(jax.vmap(field))(walks, costs))
    one = jax.jit(field)
    loop = np.stack([np.asarray(one(walks[i], costs[i])) for i in range(3)])
    assert np.all(loop.sum((1, 2)) > 1.0)
    np.testing.assert_allclose(batch, loop, rtol=1e-5, atol=1e-7)


def test_sources_ignore_padding():
    # the same room padded with blocked cells on its high sides draws the same sources and weights
    walk = _room()
    padded = np.zeros((20, 25), bool)
    padded[:walk.shape[0], :walk.shape[1]] = walk
    a = stratified_sources(jnp.asarray(walk), jax.random.PRNGKey(5), 16)
    b = stratified_sources(jnp.asarray(padded), jax.random.PRNGKey(5), 16)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    src, w = (np.asarray(x) for x in a)
    assert w.sum() == walk.sum() and np.all(walk[src[w > 0, 0], src[w > 0, 1]])


def test_fast_flow_sums_equal_the_policy_form_and_its_gradient():
    # flows.flow_sums sweeps the transposed exp-domain system (no policy array); its backward differentiates
    # the policy form (softmin._pred_weights + the flow solve). Forward: the same sums as the policy form
    # evaluated from an independent solve (edge_flows); both estimators; gradient: finite differences
    from fallrisk_jax.human.flows import flow_sums

    walk = _room()
    src = np.argwhere(walk)[::7]
    w = np.linspace(1.0, 2.0, len(src))
    cost = np.linspace(1.0, 1.4, walk.size).reshape(walk.shape)
    with jax.enable_x64(True):
        c = direction_costs(jnp.asarray(walk), jnp.asarray(cost))
        srcc = P._source_costs(walk.shape, jnp.asarray(src), jnp.float64)
        lam, inflow, _, g = P.edge_flows(c, src, 0.15, tol=1e-10, lin_rtol=1e-12)
        vis, infl, trips = jax.jit(flow_sums, static_argnums=(5, 6, 7))(
            c, jnp.float64(0.15), srcc, jnp.asarray(w), jnp.ones((1, 1, 1)), False, 1e-10, 1e-12)
        np.testing.assert_allclose(np.asarray(vis), np.einsum("s,sxy->xy", w, lam), rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(np.asarray(infl), np.einsum("s,skxy->kxy", w, inflow), rtol=1e-8,
                                   atol=1e-12)
        assert abs(float(trips) - float(np.einsum("s,s->", w, np.asarray(g).sum((1, 2))))) < 1e-9
        wv = jnp.asarray(np.cos(np.arange(walk.size)).reshape(walk.shape))

        def f(T, a, half):
            cc = P.direction_costs(jnp.asarray(walk), jnp.asarray(cost) * a)
            v, fl, _ = flow_sums(cc, T, srcc, jnp.asarray(w), jnp.ones((1, 1, 1)), half, 1e-12, 1e-13)
            return jnp.sum(v * wv) + jnp.sum(fl[3] * wv)

        # evaluated five times a sense: one jitted value-and-gradient program, not eager dispatch, and the
        # finite differences read its values (one compile a sense, not two)
        vg = jax.jit(jax.value_and_grad(f, argnums=(0, 1)), static_argnums=2)
        for half in (False, True):
            def fv(T, a, half=half):
                return vg(jnp.float64(T), jnp.float64(a), half)[0]

            gT, ga = vg(jnp.float64(0.15), jnp.float64(1.0), half)[1]
            h = 1e-5
            fdT = (fv(0.15 + h, 1.0) - fv(0.15 - h, 1.0)) / (2 * h)
            fda = (fv(0.15, 1.0 + h) - fv(0.15, 1.0 - h)) / (2 * h)
            assert abs(float(gT)) > 1e-3 and abs(float(ga)) > 1e-3
            np.testing.assert_allclose(float(gT), float(fdT), rtol=1e-4)
            np.testing.assert_allclose(float(ga), float(fda), rtol=1e-4)

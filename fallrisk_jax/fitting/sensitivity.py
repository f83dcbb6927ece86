"""Sensitivity of the risk to the parameters and to object placement (``fallrisk sensitivity``).

* ``param_gradients``: ``d risk_J / d leaf`` per object for every ``Params`` leaf (``jax.jacrev``), per unit
  of the unconstrained leaf (log / logit), i.e. per relative change of the physical value for log leaves.
* ``position_gradients``: ``d p_fall / d (x, y)`` and ``d risk_J / d (x, y)`` of each object w.r.t. its own
  horizontal position (``objects.com`` and ``.center`` moved together).
* ``advise``: for every flagged object (``p_fall >= cfg.risk.flag_p_fall``), the nearest place on the same
  support where its ``p_fall`` is under the threshold (with a margin: ``ADVICE_MARGIN x threshold``).  One
  jitted call per object (compiled once; the object index is traced) runs

  1. projected Adam (``optax.adam``) on ``log p_fall`` (smooth; the gradient does not vanish where ``p_fall``
     saturates near 0 or 1) w.r.t. the object's xy, projected exactly onto its support polygon shrunk by its
     footprint (the object's base stays fully on the support; exact for convex polygons: per edge, the
     footprint's support function along the edge normal);
  2. an honest search: ``p_fall`` on a lattice of candidate places over the shrunk polygon (one vmap);
  3. the nearest safe point of both, refined by bisection-like sampling along the segment from the current
     place (the nearest safe point on that ray).

  If neither finds a safe place, the advice says so (with the lowest ``p_fall`` found on that support).
  The moved object is scored alone (its own row of the object table, its old voxels cleared from the label
  grid, other labels kept) -- the same numbers as the full scene for the per-object fields.
"""
from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from fallrisk_jax.config import Config
from fallrisk_jax.engine.params import Params
from fallrisk_jax.engine.physics import footprint_extent
from fallrisk_jax.engine.pipeline import score
from fallrisk_jax.fitting.calibrate import any_of
from fallrisk_jax.report.atomic import write_savefig_atomic
from fallrisk_jax.scene.device import EMPTY, Scene

ADVICE_MARGIN = 0.9  # advise places with p_fall < 0.9 x threshold (not on the knife edge)
GRID_N = 24  # lattice of candidate places per axis (honest search)
STEPS = 120  # projected Adam iterations
LR = 0.01  # m: Adam step size (about 1 cm per step while the gradient keeps its sign)


def _combine(out: dict, fields, key: str):
    if key == "p_fall":  # fields as independent hazards
        return any_of(jnp.stack([out[f].p_fall for f in fields]), axis=0)
    return sum(getattr(out[f], key) for f in fields)


def _p_obj(params, scene, cfg, fields, key="p_fall"):
    """``[K]`` per-object ``p_fall`` (fields combined as independent hazards) or summed ``risk_J``."""
    return _combine(score(scene, params, cfg, fields), fields, key)


p_obj_jit = jax.jit(_p_obj, static_argnums=(2, 3, 4))


@partial(jax.jit, static_argnums=(2, 3))
def _jacobians(params, scene, cfg, fields):
    """One compiled call: ``d risk_J / d Params`` ([K] per leaf), and each object's ``d p_fall / d xy`` and
    ``d risk_J / d xy`` w.r.t. its own position ([K, 2])."""
    K = scene.objects.com.shape[0]
    z = jnp.zeros((K, 2), scene.objects.com.dtype)

    def f(p, d):
        out = score(_moved_all(scene, d), p, cfg, fields)
        return jnp.stack([_combine(out, fields, "p_fall"), _combine(out, fields, "risk_J")])  # [2, K]

    jp, jd = jax.jacrev(f, argnums=(0, 1))(params, z)  # Params of [2, K]; [2, K, K, 2]
    i = jnp.arange(K)
    return jax.tree_util.tree_map(lambda x: x[1], jp), jd[0][i, i], jd[1][i, i]


def param_gradients(scene, params: Params, cfg, fields) -> dict[str, np.ndarray]:
    """``{leaf: [K] d risk_J / d leaf}``."""
    jac, _, _ = _jacobians(params, scene, cfg, tuple(fields))
    return {k: np.asarray(v) for k, v in jac._asdict().items()}


def position_gradients(scene, params, cfg, fields) -> tuple[np.ndarray, np.ndarray]:
    """``([K, 2] d p_fall / d xy, [K, 2] d risk_J / d xy)`` of each object w.r.t. its own position."""
    _, gp, gr = _jacobians(params, scene, cfg, tuple(fields))
    return np.asarray(gp), np.asarray(gr)


def moved(scene, k, dxy: jax.Array):
    """``scene`` with object ``k`` shifted by ``dxy`` [2] (centre and COM)."""
    obj = scene.objects
    d3 = jnp.concatenate([dxy, jnp.zeros(1, dxy.dtype)])
    obj = obj._replace(com=obj.com.at[k].add(d3), center=obj.center.at[k].add(d3))
    return scene._replace(objects=obj)


def _moved_all(scene, dxy: jax.Array):
    obj = scene.objects
    d3 = jnp.concatenate([dxy, jnp.zeros(dxy.shape[:1] + (1,), dxy.dtype)], axis=1)
    return scene._replace(objects=obj._replace(com=obj.com + d3, center=obj.center + d3))


# ------------------------------------------------------------------------------------------------ advice
def alone(scene: Scene, k) -> Scene:
    """Object ``k`` as a one-object scene: its row of the table, its voxels cleared from the label grid and
    every other label shifted by one (label 0 is now object ``k``; nothing else answers to it); the same for
    the solids the wind's shelter rays meet (its own dropped, the others' labels shifted)."""
    obj = jax.tree_util.tree_map(lambda x: x[k][None], scene.objects)
    obj = obj._replace(support_label=jnp.where(obj.support_label >= 0, obj.support_label + 1,
                                               obj.support_label))
    lab = scene.grid.labels
    lab = jnp.where(lab == k, EMPTY, jnp.where(lab >= 0, lab + 1, lab))
    sol = scene.solids
    if sol is not None:
        sol = sol._replace(valid=sol.valid & (sol.label != k),
                           label=jnp.where(sol.label >= 0, sol.label + 1, sol.label))
    return scene._replace(objects=obj, grid=scene.grid._replace(labels=lab), solids=sol)


def project(p, normal, offset):
    """Exact Euclidean projection of ``p`` [2] onto ``{x : normal . x <= offset}`` ([P] half-planes, bounded).

    Candidates: ``p``, its projections onto every edge line, and every pairwise line intersection; the nearest
    feasible one is the projection (the nearest point of a convex polygon lies on one of these).
    Returns ``(x, ok)``; ``ok`` is False when the polygon is empty.
    """
    gap = normal @ p - offset  # [P]
    on_line = p[None] - gap[:, None] * normal  # [P, 2]
    n1, n2 = normal[:, None], normal[None, :]
    det = n1[..., 0] * n2[..., 1] - n1[..., 1] * n2[..., 0]  # [P, P]
    good = jnp.abs(det) > 1e-9
    dsafe = jnp.where(good, det, 1.0)
    b1, b2 = offset[:, None], offset[None, :]
    ix = (b1 * n2[..., 1] - b2 * n1[..., 1]) / dsafe
    iy = (n1[..., 0] * b2 - n2[..., 0] * b1) / dsafe
    inter = jnp.stack([ix, iy], -1).reshape(-1, 2)
    cand = jnp.concatenate([p[None], on_line, inter])
    cgood = jnp.concatenate([jnp.ones(1 + normal.shape[0], bool), good.reshape(-1)])
    feas = cgood & jnp.all(cand @ normal.T <= offset[None] + 1e-7, axis=1)
    dist = jnp.where(feas, jnp.sum((cand - p) ** 2, axis=1), jnp.inf)
    i = jnp.argmin(dist)
    return cand[i], jnp.any(feas)


def shrunk_offsets(shape, half, yaw, normal, offset):
    """Offsets of the support's half-planes moved in by the footprint's extent along each normal, so that
    ``centre`` in the shrunk polygon <=> the whole base on the support."""
    return offset - footprint_extent(shape, half, yaw, normal)


@partial(jax.jit, static_argnames=("cfg", "fields", "steps"))
def _search(scene, params, k, lattice, target, lr, cfg: Config, fields, steps: int):
    """Everything ``advise`` needs for object ``k`` in one compiled call (``k`` traced).

    ``lattice`` [M, 2]: candidate places in [0, 1]^2, mapped onto the shrunk polygon's bounding box.
    """
    one = alone(scene, k)
    obj = one.objects
    c0 = obj.com[0, :2]
    off_c = obj.center[0, :2] - c0  # centre relative to the COM
    sup = obj.support[0]
    normal = scene.surfaces.normal[sup]
    # half-planes for the COM: the centre (= COM + off_c) in the shrunk polygon
    offset = shrunk_offsets(obj.shape[0], obj.half[0], obj.yaw[0], normal,
                            scene.surfaces.offset[sup]) - normal @ off_c

    def p_at(xy):
        return _p_obj(params, moved(one, 0, xy - c0), cfg, fields)[0]

    def logp(xy):
        return jnp.log(jnp.maximum(p_at(xy), 1e-30))

    vg = jax.value_and_grad(logp)
    x_start, feasible = project(c0, normal, offset)
    opt = optax.adam(lr)

    def body(carry, _):
        x, state = carry
        lp, g = vg(x)
        upd, state = opt.update(jnp.nan_to_num(g), state, x)
        xn, _ = project(optax.apply_updates(x, upd), normal, offset)
        return (xn, state), (x, jnp.exp(lp))

    (x_last, _), (traj, traj_p) = jax.lax.scan(body, (x_start, opt.init(x_start)), None, length=steps)
    # honest search: a lattice over the shrunk polygon's bounding box (its vertices: line intersections)
    n1, n2 = normal[:, None], normal[None, :]
    det = n1[..., 0] * n2[..., 1] - n1[..., 1] * n2[..., 0]
    good = jnp.abs(det) > 1e-9
    dsafe = jnp.where(good, det, 1.0)
    ix = (offset[:, None] * n2[..., 1] - offset[None, :] * n1[..., 1]) / dsafe
    iy = (n1[..., 0] * offset[None, :] - n2[..., 0] * offset[:, None]) / dsafe
    verts = jnp.stack([ix, iy], -1).reshape(-1, 2)
    vok = good.reshape(-1) & jnp.all(verts @ normal.T <= offset[None] + 1e-7, axis=1)
    lo = jnp.min(jnp.where(vok[:, None], verts, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(vok[:, None], verts, -jnp.inf), axis=0)
    lo, hi = jnp.where(jnp.isfinite(lo), lo, c0), jnp.where(jnp.isfinite(hi), hi, c0)
    cand = lo + lattice.astype(c0.dtype) * (hi - lo)
    cand_ok = jnp.all(cand @ normal.T <= offset[None] + 1e-7, axis=1)
    M = cand.shape[0]
    cand = jnp.concatenate([cand, x_last[None]])
    cand_ok = jnp.concatenate([cand_ok, jnp.ones(1, bool)])
    ts = jnp.linspace(0.0, 1.0, M + 2, dtype=c0.dtype)[1:]  # M + 1 points along the segment, ending at it
    # the nearest safe descent iterate (the Adam path, each iterate's p_fall known from the scan)
    ok_t = (traj_p < target) & feasible
    d_t = jnp.where(ok_t, jnp.sum((traj - c0) ** 2, axis=1), jnp.inf)

    # two rounds through one vmapped evaluation (one compiled copy of the model): round 0 the lattice and
    # the descent's last iterate, then the nearest safe point of everything so far; round 1 the segment from
    # the start to that point, then the first safe sample on it (the shrunk polygon is convex)
    def rnd(carry, r):
        best, best_p, found, src, min_p, min_at = carry
        seg = x_start[None] + ts[:, None] * (best - x_start)[None]
        pts = jnp.where(r == 0, cand, seg)
        pp = jax.vmap(p_at)(pts)
        okm = jnp.where(r == 0, cand_ok, True)
        lowest = jnp.where(okm, pp, jnp.inf)
        j = jnp.argmin(lowest)
        min_at = jnp.where(lowest[j] < min_p, pts[j], min_at)
        min_p = jnp.minimum(min_p, lowest[j])
        ok = okm & (pp < target) & feasible
        # round 0: nearest to the COM among lattice + descent; round 1: first along the segment
        d_c = jnp.where(ok, jnp.where(r == 0, jnp.sum((pts - c0) ** 2, axis=1), ts), jnp.inf)
        i = jnp.argmin(d_c)
        take_c = jnp.isfinite(d_c[i]) & ((r == 1) | (d_c[i] < jnp.min(d_t)))
        it = jnp.argmin(d_t)
        take_t = (r == 0) & ~take_c & jnp.isfinite(d_t[it])
        nb = jnp.where(take_c, pts[i], jnp.where(take_t, traj[it], best))
        npf = jnp.where(take_c, pp[i], jnp.where(take_t, traj_p[it], best_p))
        nsrc = jnp.where(r == 0, jnp.where(take_c, jnp.where(i == M, 0, 1), jnp.where(take_t, 0, -1)), src)
        return (nb, npf, found | take_c | take_t, nsrc, min_p, min_at), None

    it0 = jnp.argmin(traj_p)
    init = (x_start, traj_p[0], False, -1, traj_p[it0], traj[it0])
    (best, best_p, found, src, min_p, min_at), _ = jax.lax.scan(rnd, init, jnp.arange(2))
    return {"best": best, "best_p": best_p, "found": found, "feasible": feasible, "from_gradient": src == 0,
            "min_p": min_p, "min_at": min_at, "start": x_start}


def _lattice(n: int = GRID_N) -> np.ndarray:
    t = (np.arange(n) + 0.5) / n
    return np.stack(np.meshgrid(t, t, indexing="ij"), -1).reshape(-1, 2)


def _owner_phrase(spec, support: str) -> str:
    s = spec.surface(support)
    return f"the {s.owner}'s" if s.owner != support or "/" not in support else f"{support}'s"


def advise(spec, scene, params, cfg, fields, steps: int = STEPS, lr: float = LR) -> list[dict]:
    """Advice for every flagged object (``p_fall >= cfg.risk.flag_p_fall``): where to move it on its
    support."""
    fields = tuple(fields)
    thr = cfg.risk.flag_p_fall
    p0 = np.asarray(p_obj_jit(params, scene, cfg, fields))
    dtype = scene.objects.com.dtype
    lattice = jnp.asarray(_lattice(), dtype)
    out = []
    for k, o in enumerate(spec.objects):
        if p0[k] < thr:
            continue
        r = _search(scene, params, jnp.int32(k), lattice, jnp.asarray(ADVICE_MARGIN * thr, dtype),
                    jnp.asarray(lr, dtype), cfg=cfg, fields=fields, steps=int(steps))
        r = jax.tree_util.tree_map(np.asarray, r)
        c0 = np.asarray(o.com[:2], float)
        sup = spec.surface(o.support)
        where = _owner_phrase(spec, o.support)
        item = {"object": o.name, "support": o.support, "p_fall": float(p0[k])}
        if not bool(r["feasible"]):
            item.update(resolved=False, p_fall_after=float(p0[k]), move_xy=[0.0, 0.0], distance_m=0.0,
                        method="none", advice=f"{o.name}: p_fall {p0[k]:.2f}; it is larger than its support "
                                              f"{o.support}, so no place on it is safe; secure it or move it "
                                              f"elsewhere")
            out.append(item)
            continue
        if bool(r["found"]):
            x = np.asarray(r["best"], float) - c0
            dist = float(np.linalg.norm(x))
            centre = np.asarray(sup.polygon).mean(0)
            to_c = centre - c0
            cosang = float(np.dot(x, to_c) / (np.linalg.norm(to_c) * dist + 1e-12))
            if sup.unbounded or np.linalg.norm(to_c) < 1e-3:
                toward = f"toward direction {math.degrees(math.atan2(x[1], x[0])):.0f} deg"
            elif cosang > 0.7:
                toward = f"toward {where} centre"
            elif cosang < -0.7:
                toward = f"away from {where} centre"
            else:
                toward = f"along {where} edge (direction {math.degrees(math.atan2(x[1], x[0])):.0f} deg)"
            text = (f"move {o.name} {dist * 100:.0f} cm {toward}: "
                    f"p_fall {p0[k]:.2f} -> {float(r['best_p']):.2f} (threshold {thr})")
            item.update(resolved=True, p_fall_after=float(r["best_p"]), move_xy=x.tolist(), distance_m=dist,
                        method="gradient" if bool(r["from_gradient"]) else "grid", advice=text)
        else:
            x = np.asarray(r["min_at"], float) - c0
            text = (f"{o.name}: p_fall {p0[k]:.2f}; no place on {o.support} brings it under {thr} (lowest "
                    f"{float(r['min_p']):.2f}, {np.linalg.norm(x) * 100:.0f} cm away); secure it or move it "
                    f"to another support")
            item.update(resolved=False, p_fall_after=float(r["min_p"]), move_xy=x.tolist(),
                        distance_m=float(np.linalg.norm(x)), method="none", advice=text)
        out.append(item)
    return out


# ------------------------------------------------------------------------------------------------ CLI
def _bar_plot(grads: dict, names: list[str], path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    leaves = list(grads)
    fig, ax = plt.subplots(figsize=(8, 4))
    w = 0.8 / max(len(names), 1)
    for j, n in enumerate(names):
        ax.bar(np.arange(len(leaves)) + j * w, [grads[leaf][j] for leaf in leaves], w, label=n)
    ax.set_xticks(np.arange(len(leaves)) + 0.4 - w / 2)
    ax.set_xticklabels(leaves, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("d risk_J / d leaf (J)")
    ax.axhline(0, color="k", lw=0.5)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    write_savefig_atomic(fig, path, dpi=110)
    plt.close(fig)

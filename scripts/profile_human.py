"""Profile of the human field at ``bench_human``'s batch: compile and warm time per stage, each stage jitted
alone under ``vmap`` over the batch's rooms (CPU seconds of the process and wall seconds; warm = best of
``--repeat``, ``block_until_ready``). Stages: walkable grid,
stratified sources (the per-cell noise), direction costs, hard distances (min-plus rounds), the log-domain
reference round, the exp-domain coefficients, the soft solve, the flow solve, ``primary_field`` whole, the
human field whole (``human_field``: + the limb hits and loads) and ``score_batch`` (+ barriers, risk). The
script uses only module-level functions of the package, so it measures another checkout with
``PYTHONPATH=<tree>``. Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import init_params
from fallrisk_jax.engine.pipeline import score_batch
from fallrisk_jax.human import field as F
from fallrisk_jax.human import paths as P
from fallrisk_jax.human import sweep as SW
from fallrisk_jax.human.grid import BIG
from fallrisk_jax.scene.spec import load_scene_json

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_human import DEV, _batch  # noqa: E402


def _time(fn, args, repeat):
    t0, c0 = time.perf_counter(), time.process_time()
    comp = jax.jit(fn).lower(*args).compile()
    t_c, c_c = time.perf_counter() - t0, time.process_time() - c0
    out = jax.block_until_ready(comp(*args))
    best_t, best_c = 1e9, 1e9
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(comp(*args))
        best_t, best_c = min(best_t, time.perf_counter() - t0), min(best_c, time.process_time() - c0)
    return out, dict(compile_s=round(t_c, 3), compile_cpu_s=round(c_c, 3), warm_s=round(best_t, 4),
                     warm_cpu_s=round(best_c, 4))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--voxel", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sources", type=int, default=None, help="human.n_sources (default: the config's)")
    a = ap.parse_args()
    paths = sorted((DEV / "scenes").glob("scene_*.json"))
    if not paths:
        print(f"error: {DEV} is absent: the shared dev oracle is needed", file=sys.stderr)
        raise SystemExit(2)
    specs = [load_scene_json(p) for p in paths]
    over = {} if a.sources is None else {"human.n_sources": str(a.sources)}
    cfg = load_config(None, {"grid.voxel_size_m": str(a.voxel), **over})
    params = init_params(cfg)
    h = cfg.human
    scenes, shapes = _batch(specs, cfg, a.batch)
    T = params.path_temperature
    key = jax.random.PRNGKey(h.seed)
    res, rep = {}, a.repeat

    walk, res["walkable"] = _time(jax.vmap(lambda s: F.walkable_grid(s, cfg).walk), (scenes,), rep)
    (src, wts), res["sources"] = _time(jax.vmap(lambda w: P.stratified_sources(w, key, h.n_sources)),
                                        (walk,), rep)
    c, res["direction_costs"] = _time(jax.vmap(lambda w: P.direction_costs(w, jnp.ones(w.shape))), (walk,),
                                      rep)
    srcc = jax.vmap(lambda c_, s_: P._source_costs(c_.shape[1:], s_, c_.dtype))(c, src)
    big = jnp.float32(BIG)

    def lines(c, srcc):
        return (SW.to_lines(jnp.minimum(c, big)[:, None], jnp.inf),
                SW.to_lines(jnp.minimum(srcc, big), jnp.inf))

    cl, bl = jax.jit(jax.vmap(lines))(c, srcc)

    D, res["hard"] = _time(jax.vmap(SW.minplus_lines), (cl, bl), rep)
    _, res["softmin_reference_round"] = _time(jax.vmap(lambda cl, bl, D: SW.softmin_lines(cl, bl, D, T)),
                                              (cl, bl, D), rep)

    from fallrisk_jax.human import softmin as SM
    _, res["soft_system"] = _time(jax.vmap(lambda c, s: SM.soft_system(c, T, s, h.path_tol, 100)[0]),
                                  (c, srcc), rep)
    from fallrisk_jax.human import flows as FL
    _, res["flow_sums_fwd"] = _time(
        jax.vmap(lambda c, s, w: FL._fast(c, T, s, w, jnp.zeros((1, 1, 1)), True, h.path_tol,
                                          h.path_lin_rtol)[0]), (c, srcc, wts.astype(jnp.float32)), rep)
    fg = jax.vmap(lambda w: P.FloorGrid(w, jnp.ones(w.shape), 0.1))(walk)
    _, res["primary_field"] = _time(
        jax.vmap(lambda g: P.primary_field(g, key, T, n_sources=h.n_sources, tol=h.path_tol,
                                           lin_rtol=h.path_lin_rtol).visits), (fg,), rep)
    _, res["score_batch_human"] = _time(lambda s, p: score_batch(s, p, cfg, ("human",)), (scenes, params),
                                        rep)
    _, res["score_batch_no_fields"] = _time(lambda s, p: score_batch(s, p, cfg, ()), (scenes, params), rep)
    res.update(batch=a.batch, grid=list(walk.shape[1:]), n_sources=h.n_sources,
               cpu_load_1min=round(os.getloadavg()[0], 2),
               tree=str(Path(sys.modules["fallrisk_jax"].__file__).resolve().parents[1].name))
    for k, v in res.items():
        if isinstance(v, dict):
            print(f"{k:28s} {v}")
    print(json.dumps(res))


if __name__ == "__main__":
    main()

"""Fit ``Params`` leaves to human (or simulated) choices and judgments with optax (``fallrisk fit``).

Data (formats in ``calib/README.md``) become one device pytree ``CalibData`` of index arrays with per-row
weights, so every fold of a cross-validation and the final fit run the *same* compiled step (held-out rows
get weight 0):

* pairwise choices (rankings are expanded to their pairs): Bradley-Terry / pairwise logistic loss on the model
  score ``s = logit(p_fall)``: ``softplus(-(s_winner - s_loser) / T)`` (``T``: ``temperature``, static);
* per-stimulus judgments (``k`` of ``n`` raters said "it will fall"): binomial negative log-likelihood of
  ``p_model``, divided by ``n``; an object-level row uses the object's ``p_fall``, a stimulus-level row
  (empty ``object``) uses ``1 - prod_k (1 - p_fall_k)``, the chance that anything in the scene falls.

Several fields combine as independent hazards: ``p = 1 - prod_f (1 - p_f)``.

The fitted leaves are chosen by physical name (``params.PHYSICAL``); the gradient of every other leaf is masked
to zero and, after every Adam step, each leaf is clipped to ``params.BOUNDS`` (mapped to the unconstrained
space, where the maps are monotone).  The step is ``jax.jit``-ed once per (config, fields, optimiser settings)
and ``vmap``-s ``pipeline.score`` over the padded, stacked scenes; ``TRACE_COUNT`` counts its traces.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from fallrisk_jax.fit import metrics
from fallrisk_jax.config import Config
from fallrisk_jax.errors import InputError
from fallrisk_jax.engine.params import BOUNDS, PHYSICAL, Params, from_physical, init_params, to_physical
from fallrisk_jax.engine.pipeline import score, stack_scenes
from fallrisk_jax.fit.rankings import Judgment, Pair, load_choices, load_judgments
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes

TRACE_COUNT = 0  # incremented each time the loss is traced (tests assert one trace per fit setting)
EPS = 1e-6


class CalibData(NamedTuple):
    """Device arrays. Pairs ``[P]``, judgments ``[J]``; ``*_w`` are row weights (0 = held out)."""

    pair_scene: jax.Array
    pair_win: jax.Array
    pair_lose: jax.Array
    pair_w: jax.Array
    jud_scene: jax.Array
    jud_obj: jax.Array  # -1: the stimulus as a whole
    jud_k: jax.Array  # raters saying yes
    jud_n: jax.Array
    jud_w: jax.Array


# ------------------------------------------------------------------------------------------------ data
def encode(pairs: Sequence[Pair], judgments: Sequence[Judgment], names: list[str],
           objects: dict[str, list[str]]) -> CalibData:
    """Host rows -> ``CalibData`` (scene order = ``names``; object indices into each scene's object list)."""
    sidx = {n: i for i, n in enumerate(names)}

    def obj(scene, o, what):
        if scene not in sidx:
            raise InputError(f"{what} names scene {scene!r}, which is not among the scenes loaded "
                             f"({', '.join(names[:5])}{', ...' if len(names) > 5 else ''}); pass --scenes")
        if o is None:
            return -1
        if o not in objects[scene]:
            raise InputError(f"{what} names object {o!r}, which scene {scene!r} does not have; its objects: "
                             f"{', '.join(objects[scene])}")
        return objects[scene].index(o)

    counts: dict[tuple[int, int, int], int] = {}
    for p in pairs:  # identical choices become one row weighted by their count
        key = (sidx.get(p.scene, -1), obj(p.scene, p.winner, "a choice"), obj(p.scene, p.loser, "a choice"))
        counts[key] = counts.get(key, 0) + 1
    pw = list(counts)
    jd = [(sidx.get(j.scene, -1), obj(j.scene, j.object, "a judgment"), j.p_yes * j.n_raters, j.n_raters)
          for j in judgments]
    P, J = max(len(pw), 1), max(len(jd), 1)  # keep one dummy row (weight 0) so shapes are never empty
    pa = np.zeros((P, 3), np.int32)
    if pw:
        pa[:len(pw)] = pw
    ja = np.zeros((J, 4), np.float64)
    ja[:, 3] = 1.0
    if jd:
        ja[:len(jd)] = jd
    f32 = jnp.float32
    return CalibData(jnp.asarray(pa[:, 0]), jnp.asarray(pa[:, 1]), jnp.asarray(pa[:, 2]),
                     jnp.asarray(np.r_[[counts[k] for k in pw], np.zeros(P - len(pw))], f32),
                     jnp.asarray(ja[:, 0].astype(np.int32)), jnp.asarray(ja[:, 1].astype(np.int32)),
                     jnp.asarray(ja[:, 2], f32), jnp.asarray(ja[:, 3], f32),
                     jnp.asarray(np.r_[np.ones(len(jd)), np.zeros(J - len(jd))], f32))


def batch_scenes(specs, cfg: Config):
    """Pad every scene to the common shapes and stack them (one compile for the whole batch)."""
    sh = common_shapes([needed_shapes(s, cfg) for s in specs])
    return stack_scenes([build_scene(s, cfg, sh) for s in specs])


# ------------------------------------------------------------------------------------------------ model
def model_p(params: Params, scenes, cfg: Config, fields: tuple[str, ...]) -> jax.Array:
    """``[B, K]`` p_fall (fields combined as independent hazards), 0 at padding."""
    out = jax.vmap(lambda s: score(s, params, cfg, fields))(scenes)
    keep = 1.0
    for f in fields:
        keep = keep * (1.0 - out[f].p_fall)
    return 1.0 - keep


model_p_jit = jax.jit(model_p, static_argnames=("cfg", "fields"))


def stimulus_p(p: jax.Array) -> jax.Array:
    """``[B]`` chance that anything in the scene falls (padding has p = 0)."""
    return 1.0 - jnp.prod(1.0 - p, axis=-1)


def loss_fn(params: Params, scenes, data: CalibData, cfg: Config, fields: tuple[str, ...],
            temperature: float = 1.0) -> jax.Array:
    p = jnp.clip(model_p(params, scenes, cfg, fields), EPS, 1 - EPS)
    s = jnp.log(p) - jnp.log1p(-p)
    sw = s[data.pair_scene, data.pair_win]
    sl = s[data.pair_scene, data.pair_lose]
    lp = jnp.sum(data.pair_w * jax.nn.softplus(-(sw - sl) / temperature)) / jnp.maximum(jnp.sum(data.pair_w), 1)
    po = p[data.jud_scene, jnp.maximum(data.jud_obj, 0)]
    ps = jnp.clip(stimulus_p(p)[data.jud_scene], EPS, 1 - EPS)
    pj = jnp.where(data.jud_obj >= 0, po, ps)
    nll = -(data.jud_k * jnp.log(pj) + (data.jud_n - data.jud_k) * jnp.log1p(-pj)) / data.jud_n
    # subtract the saturated model's value so a perfect fit scores 0
    q = jnp.clip(data.jud_k / data.jud_n, EPS, 1 - EPS)
    nll = nll + (q * jnp.log(q) + (1 - q) * jnp.log1p(-q))
    lj = jnp.sum(data.jud_w * nll) / jnp.maximum(jnp.sum(data.jud_w), 1)
    return lp + lj


def bounds_unconstrained(dtype=jnp.float32) -> tuple[Params, Params]:
    lo, hi = {}, {}
    for name, (leaf, fwd, _) in PHYSICAL.items():
        a, b = BOUNDS[name]
        lo[leaf], hi[leaf] = fwd(max(a, 1e-6)), fwd(min(b, 1 - 1e-6) if name == "restitution" else b)
    return (Params(**{k: jnp.asarray(lo[k], dtype) for k in Params._fields}),
            Params(**{k: jnp.asarray(hi[k], dtype) for k in Params._fields}))


def fit_mask(names: Sequence[str], dtype=jnp.float32) -> Params:
    bad = [n for n in names if n not in PHYSICAL]
    if bad:
        raise InputError(f"--fit: unknown parameter {bad[0]!r}; known: {', '.join(sorted(PHYSICAL))}")
    if not names:
        raise InputError("--fit: name at least one parameter, e.g. --fit friction_scale,motion_scale")
    leaves = {PHYSICAL[n][0] for n in names}
    return Params(**{k: jnp.asarray(1.0 if k in leaves else 0.0, dtype) for k in Params._fields})


@lru_cache(maxsize=None)
def make_step(cfg: Config, fields: tuple[str, ...], lr: float, temperature: float, method: str = "lbfgs"):
    """``(step, opt)``: one jitted optimiser step with gradient mask and bound clipping (cached per setting).

    ``method``: ``"lbfgs"`` (default; zoom line search on the same loss: the few fitted leaves sit in narrow
    valleys, e.g. ``friction x mass`` for sliding, where Adam crawls) or ``"adam"`` (step size ``lr``).
    """
    opt = optax.lbfgs() if method == "lbfgs" else optax.adam(lr)

    @jax.jit
    def step(params, opt_state, mask, lo, hi, scenes, data):
        global TRACE_COUNT
        TRACE_COUNT += 1
        state_in = opt_state

        def masked(a, m):
            return jnp.where(m > 0, jnp.nan_to_num(a), 0.0)

        def value(p):
            return loss_fn(p, scenes, data, cfg, fields, temperature)

        loss, g = jax.value_and_grad(value)(params)
        g = jax.tree_util.tree_map(masked, g, mask)
        if method == "lbfgs":
            upd, opt_state = opt.update(g, opt_state, params, value=loss, grad=g, value_fn=value)
        else:
            upd, opt_state = opt.update(g, opt_state, params)
        opt_state = jax.tree_util.tree_map(lambda new, old: new.astype(old.dtype), opt_state, state_in)
        upd = jax.tree_util.tree_map(masked, upd, mask)
        params = optax.apply_updates(params, upd)
        params = jax.tree_util.tree_map(jnp.clip, params, lo, hi)
        return params, opt_state, loss

    return step, opt


def _strong(tree):
    """Strongly typed copies of the leaves (a weakly typed initial state would retrace the step once)."""
    return jax.tree_util.tree_map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype), tree)


def fit(params: Params, scenes, data: CalibData, cfg: Config, fields: tuple[str, ...], fit_names: Sequence[str],
        steps: int = 100, lr: float = 0.05, temperature: float = 1.0, progress: bool = False,
        desc: str = "fit", method: str = "lbfgs") -> tuple[Params, list[float]]:
    """Optimise the named leaves (others frozen), clipped to the bounds. Returns ``(params, losses)``."""
    step, opt = make_step(cfg, tuple(fields), float(lr), float(temperature), method)
    mask = fit_mask(fit_names)
    lo, hi = bounds_unconstrained()
    params = _strong(jax.tree_util.tree_map(jnp.clip, params, lo, hi))
    state = _strong(opt.init(params))
    losses = []
    it = range(steps)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(it, desc=desc, leave=False)
        it = bar
    for _ in it:
        params, state, loss = step(params, state, mask, lo, hi, scenes, data)
        lv = float(loss)
        losses.append(lv)
        if bar is not None:
            bar.set_postfix(loss=f"{lv:.4f}")
    return params, losses


# ------------------------------------------------------------------------------------------------ params.json
def load_params_json(path: str | Path, cfg: Config) -> Params:
    """``{"params": {physical name: value}}`` over ``init_params(cfg)``; unknown/out-of-bound -> InputError."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such file; give the params.json written by `fallrisk fit`") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: not valid JSON ({e}); expected {{\"params\": {{\"friction_scale\": 0.7}}}}") \
            from None
    if not isinstance(d, dict) or not isinstance(d.get("params"), dict):
        raise InputError(f"{p}: expected a JSON object {{\"params\": {{name: value}}}}")
    try:
        return from_physical(d["params"], base=init_params(cfg))
    except InputError as e:
        raise InputError(f"{p}: {e}") from None


def write_params_json(path: str | Path, params: Params, fitted: Sequence[str] = (), extra: dict | None = None):
    phys = to_physical(params)
    for n, (lo, hi) in BOUNDS.items():  # float32 round trip may step just outside a bound
        phys[n] = min(max(phys[n], lo), hi)
    out = {"params": phys, "fitted": list(fitted)}
    if extra:
        out.update(extra)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=2) + "\n")


# ------------------------------------------------------------------------------------------------ CV
def fold_of(names: list[str], k: int, seed: int = 0) -> np.ndarray:
    """Fold id of each scene (scenes are the unit held out)."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(names))
    f = np.empty(len(names), int)
    f[perm] = np.arange(len(names)) % k
    return f


def with_weights(data: CalibData, pair_keep: np.ndarray, jud_keep: np.ndarray) -> CalibData:
    return data._replace(pair_w=data.pair_w * jnp.asarray(pair_keep, data.pair_w.dtype),
                         jud_w=data.jud_w * jnp.asarray(jud_keep, data.jud_w.dtype))


def predictions(params: Params, scenes, data: CalibData, cfg: Config, fields) -> dict:
    """Host arrays: model p of every judgment row and model score difference of every pair."""
    p = np.asarray(model_p_jit(params, scenes, cfg, tuple(fields)))
    ps = 1.0 - np.prod(1.0 - p, axis=-1)
    js, jo = np.asarray(data.jud_scene), np.asarray(data.jud_obj)
    pj = np.where(jo >= 0, p[js, np.maximum(jo, 0)], ps[js])
    pc = np.clip(p, EPS, 1 - EPS)
    s = np.log(pc) - np.log1p(-pc)
    d = s[np.asarray(data.pair_scene), np.asarray(data.pair_win)] - s[np.asarray(data.pair_scene),
                                                                       np.asarray(data.pair_lose)]
    return {"p_judgment": pj, "pair_margin": d}


def heldout_metrics(pred: dict, data: CalibData, pair_rows: np.ndarray, jud_rows: np.ndarray) -> dict:
    out = {}
    if pair_rows.any():
        d = pred["pair_margin"][pair_rows]
        out["pair_accuracy"] = float(np.mean((d > 0) + 0.5 * (d == 0)))
        out["n_pairs"] = int(pair_rows.sum())
    if jud_rows.sum() >= 3:
        y = np.asarray(data.jud_k / data.jud_n)[jud_rows]
        x = pred["p_judgment"][jud_rows]
        out["pearson"] = metrics.pearson(x, y)
        out["spearman"] = metrics.spearman(x, y)
        out["n_judgments"] = int(jud_rows.sum())
    return out


# ------------------------------------------------------------------------------------------------ CLI
def _load_scene_dir(d: Path):
    from fallrisk_jax.scene.spec import load_scene_json
    if not d.is_dir():
        raise InputError(f"--scenes {d}: not a folder; give the folder of the scenes' .json files")
    files = sorted(d.glob("*.json"))
    specs = []
    for f in files:
        try:
            specs.append(load_scene_json(f))
        except InputError as e:
            raise InputError(f"{f}: {e}") from None
    if not specs:
        raise InputError(f"--scenes {d}: no .json scene files there")
    return specs


def _read_data(path: Path, index: dict):
    if not path.exists():
        raise InputError(f"{path}: no such file; check the path")
    first = next((ln for ln in path.read_text(encoding="utf-8-sig").splitlines() if ln.strip()), "")
    if "p_yes" in {c.strip() for c in first.split(",")}:
        return [], load_judgments(path, index)
    return load_choices(path, index), []

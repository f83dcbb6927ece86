"""Fit ``Params`` leaves to human (or simulated) choices and judgments with optax (``fallrisk fit``).

Data (formats in ``calib/README.md``) become one device pytree ``CalibData`` of index arrays with per-row
weights, so every fold of a cross-validation and the final fit run the *same* compiled step (held-out rows
get weight 0):

* pairwise choices (rankings are expanded to their pairs): Bradley-Terry / pairwise logistic loss on the model
  score ``s = logit(p_fall)``: ``softplus(-(s_winner - s_loser) / T)`` (``T``: ``temperature``, static);
* per-stimulus judgments (``k`` of ``n`` raters said "it will fall"): binomial negative log-likelihood of
  ``p_model``, divided by ``n``; an object-level row uses the object's ``p_fall``, a stimulus-level row
  (empty ``object``) uses ``1 - prod_k (1 - p_fall_k)``, the chance that anything in the scene falls.

Several fields combine as independent hazards: ``p = 1 - prod_f (1 - p_f)`` (``any_of``).

``fit_model`` fits any parameter pytree described by a ``params.Space`` (the engine's ``Params``, or a tuple
of it and an experiment's own leaves, ``params.Joint``) for any hashable ``model(theta, scenes) -> [B, K]``
p_fall; ``fit`` is it for the engine's fields (``EngineModel``).  Leaves are chosen by physical name; the rest
are frozen (``optax.transforms.freeze``), and every step is projected onto the bounds mapped to the
unconstrained space (``optax.projections.projection_box``; the maps are monotone).  The step is ``jax.jit``-ed
once per (model, optimiser settings, fitted names) and ``vmap``-s the model over the padded, stacked scenes;
``TRACE_COUNT`` counts its traces.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from fallrisk_jax.config import Config
from fallrisk_jax.engine.params import PARAMS, Params, Space, from_physical, init_params
from fallrisk_jax.engine.pipeline import score, stack_scenes
from fallrisk_jax.errors import InputError, read_parsed
from fallrisk_jax.fitting import metrics
from fallrisk_jax.fitting.rankings import Judgment, Pair, load_choices, load_judgments
from fallrisk_jax.report.atomic import write_json_atomic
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
def any_of(p, axis=-1) -> jax.Array:
    """Chance that at least one of independent events happens, ``1 - prod(1 - p)`` along ``axis``: fields as
    independent hazards, or anything in a scene falling (padding has p = 0)."""
    return 1.0 - jnp.prod(1.0 - jnp.asarray(p), axis=axis)


def model_p(params: Params, scenes, cfg: Config, fields: tuple[str, ...]) -> jax.Array:
    """``[B, K]`` p_fall (fields combined as independent hazards), 0 at padding."""
    out = jax.vmap(lambda s: score(s, params, cfg, fields))(scenes)
    return any_of(jnp.stack([out[f].p_fall for f in fields]), axis=0)


model_p_jit = jax.jit(model_p, static_argnames=("cfg", "fields"))


@dataclass(frozen=True)
class EngineModel:
    """The engine's fields as a model for ``fit_model``: ``(Params, stacked scenes) -> [B, K]`` p_fall.
    Hashable (by config and fields), so the compiled step is reused across folds and data sets."""

    cfg: Config
    fields: tuple[str, ...]

    def __call__(self, params: Params, scenes) -> jax.Array:
        return model_p(params, scenes, self.cfg, self.fields)


def stimulus_p(p: jax.Array) -> jax.Array:
    """``[B]`` chance that anything in the scene falls (padding has p = 0)."""
    return any_of(p, axis=-1)


def loss_of(p: jax.Array, data: CalibData, temperature: float = 1.0) -> jax.Array:
    """The fitting loss of a model's ``[B, K]`` p_fall: pairwise logistic plus binomial deviance per rater."""
    p = jnp.clip(p, EPS, 1 - EPS)
    s = jnp.log(p) - jnp.log1p(-p)
    sw = s[data.pair_scene, data.pair_win]
    sl = s[data.pair_scene, data.pair_lose]
    lp = (jnp.sum(data.pair_w * jax.nn.softplus(-(sw - sl) / temperature))
          / jnp.maximum(jnp.sum(data.pair_w), 1))
    po = p[data.jud_scene, jnp.maximum(data.jud_obj, 0)]
    ps = jnp.clip(stimulus_p(p)[data.jud_scene], EPS, 1 - EPS)
    pj = jnp.where(data.jud_obj >= 0, po, ps)
    nll = -(data.jud_k * jnp.log(pj) + (data.jud_n - data.jud_k) * jnp.log1p(-pj)) / data.jud_n
    # subtract the saturated model's value so a perfect fit scores 0
    q = jnp.clip(data.jud_k / data.jud_n, EPS, 1 - EPS)
    nll = nll + (q * jnp.log(q) + (1 - q) * jnp.log1p(-q))
    lj = jnp.sum(data.jud_w * nll) / jnp.maximum(jnp.sum(data.jud_w), 1)
    return lp + lj


def loss_fn(params: Params, scenes, data: CalibData, cfg: Config, fields: tuple[str, ...],
            temperature: float = 1.0) -> jax.Array:
    return loss_of(model_p(params, scenes, cfg, fields), data, temperature)


def bounds_unconstrained(dtype=jnp.float32) -> tuple[Params, Params]:
    return PARAMS.box(dtype)


def fit_mask(names: Sequence[str], dtype=jnp.float32) -> Params:
    """1 for every leaf named (physical names), 0 for the rest; unknown or no names -> InputError."""
    frozen = PARAMS.frozen(names)
    return jax.tree_util.tree_map(lambda f: jnp.asarray(0.0 if f else 1.0, dtype), frozen)


@cache
def make_step(model, lr: float, temperature: float, method: str, frozen):
    """``(step, init, value)``: one jitted optimiser step for ``model`` (cached per setting; ``frozen`` is the
    pytree of bools of the leaves held fixed), and the jitted loss alone (``value(params, scenes, data)``).

    The optimiser is optax throughout: ``zero_nans`` and ``transforms.freeze(frozen)`` on the gradient, then
    ``"lbfgs"`` (default; zoom line search on the same loss: the few fitted leaves sit in narrow valleys, e.g.
    ``friction x mass`` for sliding, where Adam crawls) or ``"adam"`` (step size ``lr``), and the step is
    projected onto the bounds' box (``optax.projections.projection_box``).
    """
    prep = optax.chain(optax.zero_nans(), optax.transforms.freeze(frozen))
    inner = optax.lbfgs() if method == "lbfgs" else optax.adam(lr)

    def init(params):
        return prep.init(params), inner.init(params)

    @jax.jit
    def step(params, opt_state, lo, hi, scenes, data):
        global TRACE_COUNT
        TRACE_COUNT += 1

        def value(p):
            return loss_of(model(p, scenes), data, temperature)

        loss, g = jax.value_and_grad(value)(params)
        g, prep_state = prep.update(g, opt_state[0])
        if method == "lbfgs":
            upd, inner_state = inner.update(g, opt_state[1], params, value=loss, grad=g, value_fn=value)
        else:
            upd, inner_state = inner.update(g, opt_state[1], params)
        # keep the state's dtypes (a weakly typed leaf coming back strong would retrace the step)
        new_state = jax.tree_util.tree_map(lambda new, old: new.astype(old.dtype), (prep_state, inner_state),
                                           opt_state)
        params = optax.projections.projection_box(optax.apply_updates(params, upd), lo, hi)
        return params, new_state, loss

    @jax.jit
    def value(params, scenes, data):
        return loss_of(model(params, scenes), data, temperature)

    return step, init, value


def _strong(tree):
    """Strongly typed copies of the leaves (a weakly typed initial state would retrace the step once)."""
    return jax.tree_util.tree_map(lambda x: jnp.array(x, dtype=jnp.asarray(x).dtype), tree)


def fit_model(theta, model, scenes, data: CalibData, fit_names: Sequence[str], space: Space = PARAMS,
              steps: int = 100, lr: float = 0.05, temperature: float = 1.0, progress: bool = False,
              desc: str = "fit", method: str = "lbfgs", tol: float = 0.0, patience: int = 3):
    """Optimise the named leaves of any parameter pytree ``theta`` (described by ``space``; the others
    frozen) for ``model(theta, scenes) -> [B, K]`` p_fall, inside the bounds. Returns ``(theta, losses)``.

    ``tol > 0`` stops early once the loss has changed by at most ``tol x max(1, |loss|)`` on ``patience``
    steps in a row (converged: L-BFGS typically gets there in a few steps, and each further step costs a
    full forward and backward pass); ``tol = 0`` runs all ``steps``.

    ``losses[k]`` is the loss at the ``k``-th iterate, the start and the last one included, and the returned
    ``theta`` is the iterate of the lowest (``min(losses)``): a step projected onto a bound, or an L-BFGS step
    at a bound, can end above where the fit has been (seen: a quake refit whose last step was worse than its
    start)."""
    step, init, value = make_step(model, float(lr), float(temperature), method, space.frozen(list(fit_names)))
    lo, hi = space.box()
    theta = _strong(optax.projections.projection_box(theta, lo, hi))
    state = _strong(init(theta))
    losses = []
    it = range(steps)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(it, desc=desc, leave=False)
        it = bar
    flat = 0
    best = (np.inf, theta)
    for _ in it:
        before = theta
        theta, state, loss = step(theta, state, lo, hi, scenes, data)
        lv = float(loss)  # the loss at ``before``
        if lv < best[0]:
            best = (lv, before)
        if losses:
            flat = flat + 1 if abs(losses[-1] - lv) <= tol * max(1.0, abs(lv)) else 0
        losses.append(lv)
        if bar is not None:
            bar.set_postfix(loss=f"{lv:.4f}")
        if tol > 0 and flat >= patience:
            break
    if bar is not None:
        bar.close()
    if losses:  # the last iterate's own loss: one forward pass, no gradient or line search
        lv = float(value(theta, scenes, data))
        losses.append(lv)
        if lv <= best[0]:
            best = (lv, theta)
    return best[1], losses


def fit(params: Params, scenes, data: CalibData, cfg: Config, fields: tuple[str, ...],
        fit_names: Sequence[str], steps: int = 100, lr: float = 0.05, temperature: float = 1.0,
        progress: bool = False, desc: str = "fit", method: str = "lbfgs",
        tol: float = 0.0) -> tuple[Params, list[float]]:
    """``fit_model`` for the engine's fields and ``Params``: optimise the named leaves (others frozen) inside
    the bounds. Returns ``(params, losses)``."""
    return fit_model(params, EngineModel(cfg, tuple(fields)), scenes, data, fit_names, PARAMS, steps, lr,
                     temperature, progress, desc, method, tol)


# ------------------------------------------------------------------------------------------------ params.json
def load_params_json(path: str | Path, cfg: Config) -> Params:
    """``{"params": {physical name: value}}`` over ``init_params(cfg)``; unknown/out-of-bound ->
    InputError."""
    p = Path(path)
    d = read_parsed(p, json.loads, "JSON", missing_fix="give the params.json written by `fallrisk fit`",
                    invalid_fix='expected {"params": {"friction_scale": 0.7}}')
    if not isinstance(d, dict) or not isinstance(d.get("params"), dict):
        raise InputError(f"{p}: expected a JSON object {{\"params\": {{name: value}}}}; give the params.json "
                         f"written by `fallrisk fit`, e.g. {{\"params\": {{\"friction_scale\": 0.7}}}}")
    try:
        return from_physical(d["params"], base=init_params(cfg))
    except InputError as e:
        raise InputError(f"{p}: {e}") from None


def write_params_json(path: str | Path, params: Params, fitted: Sequence[str] = (), extra: dict | None = None,
                      space: Space = PARAMS):
    phys = space.to_physical(params)
    for n, (lo, hi) in space.bounds.items():  # float32 round trip may step just outside a bound
        phys[n] = min(max(phys[n], lo), hi)
    out = {"params": phys, "fitted": list(fitted)}
    if extra:
        out.update(extra)
    write_json_atomic(path, out, indent=2, digits=None)  # full precision: a refit reloads the same Params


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
    return predictions_of(np.asarray(model_p_jit(params, scenes, cfg, tuple(fields))), data)


def predictions_of(p: np.ndarray, data: CalibData) -> dict:
    """``predictions`` from a model's ``[B, K]`` p_fall (any model)."""
    ps = np.asarray(stimulus_p(p))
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

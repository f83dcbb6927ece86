"""Sensitivity of the risk to the parameters and to object placement (``fallrisk sensitivity``).

* ``param_gradients``: ``d risk_J / d leaf`` per object for every ``Params`` leaf (``jax.jacrev``), reported
  per physical unit of log/logit leaves (i.e. per unit of the unconstrained leaf).
* ``advise``: for every flagged object (``p_fall >= cfg.risk.flag_p_fall``) projected gradient descent on
  ``p_fall`` w.r.t. its horizontal position (``objects.com`` and ``.center`` xy moved together), projected onto
  its support polygon shrunk by the object's footprint radius, stopping once ``p_fall`` is under the threshold.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .config import load_config
from .errors import InputError
from .params import Params, init_params
from .pipeline import score
from .scene import build_scene


def _p_obj(params, scene, cfg, fields, key="p_fall"):
    out = score(scene, params, cfg, fields)
    keep = 1.0
    if key == "p_fall":
        for f in fields:
            keep = keep * (1.0 - out[f].p_fall)
        return 1.0 - keep
    return sum(getattr(out[f], key) for f in fields)


def param_gradients(scene, params: Params, cfg, fields) -> dict[str, np.ndarray]:
    """``{leaf: [K] d risk_J / d leaf}``."""
    jac = jax.jit(jax.jacrev(_p_obj), static_argnums=(2, 3, 4))(params, scene, cfg, tuple(fields), "risk_J")
    return {k: np.asarray(v) for k, v in jac._asdict().items()}


def moved(scene, k: int, dxy: jax.Array):
    obj = scene.objects
    d3 = jnp.concatenate([dxy, jnp.zeros(1, dxy.dtype)])
    obj = obj._replace(com=obj.com.at[k].add(d3), center=obj.center.at[k].add(d3))
    return scene._replace(objects=obj)


def project_polygon(p: np.ndarray, normal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Nearest point of ``{x : normal . x <= offset}`` to ``p`` (cyclic projections; exact for one violated edge)."""
    x = np.array(p, float)
    for _ in range(50):
        viol = normal @ x - offset
        i = int(np.argmax(viol))
        if viol[i] <= 1e-9:
            break
        x = x - viol[i] * normal[i]
    return x


def advise(spec, scene, params, cfg, fields, steps: int = 200, lr: float = 0.01) -> list[dict]:
    p_of = jax.jit(lambda dxy, k: _p_obj(params, moved(scene, k, dxy), cfg, tuple(fields))[k])
    g_of = jax.jit(jax.value_and_grad(lambda dxy, k: _p_obj(params, moved(scene, k, dxy), cfg, tuple(fields))[k]))
    p0 = np.asarray(_p_obj(params, scene, cfg, tuple(fields)))
    thr = cfg.risk.flag_p_fall
    out = []
    for k, o in enumerate(spec.objects):
        if p0[k] < thr:
            continue
        sup = int(scene.objects.support[k])
        normal = np.asarray(scene.surfaces.normal[sup])
        rad = 0.5 * float(np.hypot(o.size[0], o.size[1]))
        offset = np.asarray(scene.surfaces.offset[sup]) - rad  # keep the footprint on the support
        c0 = np.asarray(o.com[:2], float)
        x = np.zeros(2)
        p = float(p0[k])
        for _ in range(steps):
            v, g = g_of(jnp.asarray(x, jnp.float32), k)
            p = float(v)
            if p < thr:
                break
            g = np.asarray(g, float)
            n = np.linalg.norm(g)
            if not np.isfinite(n) or n == 0:
                # flat: head for the support's centre
                g = x + c0 - np.asarray(spec.surface(o.support).polygon).mean(0)
                n = np.linalg.norm(g) + 1e-12
            x = project_polygon(c0 + x - lr * g / n, normal, offset) - c0
        p = float(p_of(jnp.asarray(x, jnp.float32), k))
        dist = float(np.linalg.norm(x))
        centre = np.asarray(spec.surface(o.support).polygon).mean(0)
        toward = "toward the support's centre" if np.dot(x, centre - c0) > 0 else "away from the support's centre"
        ok = p < thr
        text = (f"move {o.name} {dist * 100:.0f} cm {toward} (direction {np.degrees(np.arctan2(x[1], x[0])):.0f} deg)"
                f": p_fall {p0[k]:.2f} -> {p:.2f}" + ("" if ok else f" (no place on {o.support} brings it under "
                                                               f"{thr}; secure or remove it)"))
        out.append({"object": o.name, "p_fall": float(p0[k]), "p_fall_after": p, "move_xy": x.tolist(),
                    "distance_m": dist, "resolved": ok, "advice": text})
    return out


def _bar_plot(grads: dict, names: list[str], path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    leaves = list(grads)
    fig, ax = plt.subplots(figsize=(8, 4))
    w = 0.8 / max(len(names), 1)
    for j, n in enumerate(names):
        ax.bar(np.arange(len(leaves)) + j * w, [grads[l][j] for l in leaves], w, label=n)
    ax.set_xticks(np.arange(len(leaves)) + 0.4 - w / 2)
    ax.set_xticklabels(leaves, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("d risk_J / d leaf (J)")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sensitivity_main(argv=None) -> int:
    from .spec import load_scene_json
    ap = argparse.ArgumentParser(prog="fallrisk sensitivity")
    ap.add_argument("input", help="primitive scene .json")
    ap.add_argument("--field", default="earthquake")
    ap.add_argument("--out", default=None)
    ap.add_argument("--config", default=None)
    a = ap.parse_args(argv)
    from .fields import FIELDS
    fields = tuple(f.strip() for f in a.field.split(",") if f.strip())
    for f in fields:
        if f not in FIELDS:
            raise InputError(f"--field: unknown field {f!r}; known: {', '.join(sorted(FIELDS))}")
    cfg = load_config(a.config)
    spec = load_scene_json(a.input)
    if not spec.objects:
        raise InputError(f"{a.input}: the scene has no objects")
    scene = build_scene(spec, cfg)
    params = init_params(cfg)
    grads = param_gradients(scene, params, cfg, fields)
    names = [o.name for o in spec.objects]
    K = len(names)
    grads = {k: v[:K] for k, v in grads.items()}
    print("d risk_J / d leaf (J per unit of the unconstrained leaf)")
    print("object".ljust(16) + "".join(k[:14].rjust(15) for k in grads))
    for j, n in enumerate(names):
        print(n[:16].ljust(16) + "".join(f"{grads[k][j]:15.4g}" for k in grads))
    adv = advise(spec, scene, params, cfg, fields)
    for a_ in adv:
        print(a_["advice"])
    if not adv:
        print(f"no object has p_fall >= {cfg.risk.flag_p_fall}")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sensitivity.json").write_text(json.dumps(
            {"fields": list(fields), "param_gradients": {k: v.tolist() for k, v in grads.items()},
             "objects": names, "advice": adv}, indent=2) + "\n")
        _bar_plot(grads, names, out / "param_gradients.png")
    return 0

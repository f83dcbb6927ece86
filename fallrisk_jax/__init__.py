"""fallrisk_jax: which objects in a room may fall, and why (Zheng et al., ICRA 2014), in JAX.

The public API, from file to risk::

    import fallrisk_jax as fr

    cfg = fr.load_config(overrides={"earthquake.pga_g": 0.5})
    spec = fr.load_scene("room.json", cfg)          # scene JSON, or a scan (PLY/PCD/XYZ/NPY, mesh, RGB-D dir)
    scene = fr.build_scene(spec, cfg)               # host -> padded device pytree
    out = fr.score_jit(scene, fr.init_params(cfg), cfg, ("earthquake", "wind"))
    out["earthquake"].p_fall                        # [K] per object, in spec.objects order

``score`` is the pure function (compose it under ``jax.grad`` / ``jax.vmap``), ``score_jit`` its jitted form,
``score_batch`` vmaps it over stacked scenes, ``fit`` fits ``Params`` to judgments (optax).

Subpackages, in pipeline order: ``scene`` (formats, device scene), ``perception`` (scan -> scene),
``engine`` (params, physics, fields, risk, pipeline), ``human`` (the human field), ``fitting`` (calibration,
metrics, sensitivity), ``validate`` (MuJoCo), ``report`` (risk.json, figures, report.html), ``physion``
(the Physion towers experiment, a client of the engine), ``commands`` and ``cli`` (the command line).
Names are imported lazily, so ``import fallrisk_jax`` stays cheap.
"""
from __future__ import annotations

import importlib.metadata
from typing import TYPE_CHECKING

from fallrisk_jax.lazy import lazy_getattr

try:  # one source: the version in pyproject.toml, as installed
    __version__ = importlib.metadata.version("fallrisk_jax")
except importlib.metadata.PackageNotFoundError:  # pragma: no cover (a source tree that was never installed)
    __version__ = "0+unknown"

_EXPORTS = {
    "load_config": "fallrisk_jax.config",
    "Config": "fallrisk_jax.config",
    "load_scene": "fallrisk_jax.inputs",
    "read_input": "fallrisk_jax.inputs",
    "perceive": "fallrisk_jax.perception.pipeline",
    "build_scene": "fallrisk_jax.scene.device",
    "score": "fallrisk_jax.engine.pipeline",
    "score_jit": "fallrisk_jax.engine.pipeline",
    "score_batch": "fallrisk_jax.engine.pipeline",
    "stack_scenes": "fallrisk_jax.engine.pipeline",
    "Params": "fallrisk_jax.engine.params",
    "init_params": "fallrisk_jax.engine.params",
    "fit": "fallrisk_jax.fitting.calibrate",
    "InputError": "fallrisk_jax.errors",
}
# a literal list (tools read it statically); tests/test_api.py checks it names exactly _EXPORTS + __version__
__all__ = [
    "Config", "InputError", "Params", "build_scene", "fit", "init_params", "load_config", "load_scene",
    "perceive", "read_input", "score", "score_batch", "score_jit", "stack_scenes", "__version__",
]


__getattr__ = lazy_getattr(__name__, globals(), _EXPORTS)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # pragma: no cover
    from fallrisk_jax.config import Config, load_config
    from fallrisk_jax.engine.params import Params, init_params
    from fallrisk_jax.engine.pipeline import score, score_batch, score_jit, stack_scenes
    from fallrisk_jax.errors import InputError
    from fallrisk_jax.fitting.calibrate import fit
    from fallrisk_jax.inputs import load_scene, read_input
    from fallrisk_jax.perception.pipeline import perceive
    from fallrisk_jax.scene.device import build_scene

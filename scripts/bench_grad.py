"""Gradient of the calibration loss over a batch of 32 scenes vs the forward pass (compile and warm timed
separately, block_until_ready). Last line: one JSON object; target ratio <= 3."""
import json
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_calibrate import synthetic_scene  # noqa: E402

from fallrisk_jax.config import load_config  # noqa: E402
from fallrisk_jax.engine.params import init_params  # noqa: E402
from fallrisk_jax.fitting import calibrate  # noqa: E402
from fallrisk_jax.fitting.rankings import Judgment, scenes_index  # noqa: E402

FIELDS = ("earthquake", "wind")
cfg = load_config(None)
specs = [synthetic_scene(i) for i in range(32)]
scenes = calibrate.batch_scenes(specs, cfg)
juds = [Judgment(s.name, o.name, 0.3, 50) for s in specs for o in s.objects]
data = calibrate.encode([], juds, [s.name for s in specs], scenes_index(specs))
p = init_params(cfg)
# scenes and data are arguments, not closed-over constants: XLA could otherwise constant-fold everything that
# does not depend on the parameters (e.g. the wind exposure ray march) into the compiled program
fwd = jax.jit(lambda p, s, d: calibrate.loss_fn(p, s, d, cfg, FIELDS))
grd = jax.jit(jax.value_and_grad(lambda p, s, d: calibrate.loss_fn(p, s, d, cfg, FIELDS)))


def timed(f, n=5):
    t = time.perf_counter()
    jax.block_until_ready(f(p, scenes, data))
    c = time.perf_counter() - t
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        out = f(p, scenes, data)
        jax.block_until_ready(out)  # the loss (forward) or (loss, every leaf's gradient)
        ts.append(time.perf_counter() - t)
    return c, min(ts), out


cf, tf, lf = timed(fwd)
cg, tg, (lg, g) = timed(grd)
assert abs(float(lf) - float(lg)) <= 1e-5 * max(1.0, abs(float(lf))), (lf, lg)  # the same loss
gnorm = {k: float(v) for k, v in g._asdict().items()}
assert any(v != 0.0 for v in gnorm.values())  # the gradient is really computed (not dead code)


print(json.dumps({"loss": round(float(lf), 6), "n_nonzero_grad_leaves": sum(v != 0.0 for v in gnorm.values()),
                  "batch": 32, "fields": list(FIELDS), "compile_fwd_s": round(cf, 3),
                  "compile_grad_s": round(cg, 3), "fwd_s": round(tf, 5), "grad_s": round(tg, 5),
                  "ratio": round(tg / tf, 3), "target_ratio": 3.0,
                  "device": str(jax.devices()[0]),
                  "note": "the wind exposure ray march is under stop_gradient: the backward pass does not "
                          "differentiate it"}))

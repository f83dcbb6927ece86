"""Gradient of the calibration loss over a batch of 32 scenes vs the forward pass (compile and warm timed
separately, block_until_ready). Last line: one JSON object; target ratio <= 3."""
import json
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fallrisk_jax import calibrate  # noqa: E402
from fallrisk_jax.config import load_config  # noqa: E402
from fallrisk_jax.params import init_params  # noqa: E402
from fallrisk_jax.rankings import Judgment, scenes_index  # noqa: E402
from test_calibrate import synthetic_scene  # noqa: E402

FIELDS = ("earthquake", "wind")
cfg = load_config(None)
specs = [synthetic_scene(i) for i in range(32)]
scenes = calibrate.batch_scenes(specs, cfg)
juds = [Judgment(s.name, o.name, 0.3, 50) for s in specs for o in s.objects]
data = calibrate.encode([], juds, [s.name for s in specs], scenes_index(specs))
p = init_params(cfg)
fwd = jax.jit(lambda p: calibrate.loss_fn(p, scenes, data, cfg, FIELDS))
grd = jax.jit(jax.value_and_grad(lambda p: calibrate.loss_fn(p, scenes, data, cfg, FIELDS)))


def timed(f, n=5):
    t = time.perf_counter()
    jax.block_until_ready(f(p))
    c = time.perf_counter() - t
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        jax.block_until_ready(f(p))
        ts.append(time.perf_counter() - t)
    return c, min(ts)


cf, tf = timed(fwd)
cg, tg = timed(grd)
print(json.dumps({"batch": 32, "fields": list(FIELDS), "compile_fwd_s": round(cf, 3), "compile_grad_s": round(cg, 3),
                  "fwd_s": round(tf, 5), "grad_s": round(tg, 5), "ratio": round(tg / tf, 3), "target_ratio": 3.0,
                  "device": str(jax.devices()[0])}))

"""Several devices: ``score_batch`` shards a batch over a ``scenes`` mesh axis and agrees with one device.

The two-device runs happen in a child process, because ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
must be set before JAX is imported. Inside it the same batch (an odd number of rooms, so one padding room is
added) is scored sharded over both CPU devices; each device's shard is scored again on one device
(``devices=[d0]``: the plain jitted vmap), which must give the same numbers (bit for bit where the devices run
that same program, to 1e-6 where they run one ``shard_map`` program); and every room is scored
alone with ``score_jit`` (the independent reference: equal at float32 tolerance). The outputs must come back
unpadded, and a batch of four in two shards of two rooms, one per device.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from fallrisk_jax.engine.sharding import batch_size, pad_batch, unpad

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, sys
import jax, numpy as np
from fallrisk_jax.config import load_config
from fallrisk_jax.engine.params import from_physical, init_params
from fallrisk_jax.engine.pipeline import _vmapped, score_batch, score_jit, stack_scenes
from fallrisk_jax.engine.sharding import strategy
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
from fallrisk_jax.scene.spec import parse_scene
from tests.helpers import box, cup, scene_dict

fields = tuple(sys.argv[1].split(","))
if "quake_host" in fields:  # a plug-in field with a host callback (a user's field may have one)
    from fallrisk_jax.engine import fields as F

    def quake_host(scene, geom, params, cfg):
        load = F.earthquake(scene, geom, params, cfg)
        tip = jax.pure_callback(lambda x: np.asarray(x) * np.float32(1.0),
                                jax.ShapeDtypeStruct(load.w_tip.shape, load.w_tip.dtype), load.w_tip,
                                vmap_method="sequential")
        return load._replace(w_tip=tip)

    F.register_field("quake_host", quake_host)
sets = json.loads(sys.argv[2])
cfg = load_config(None, sets)
room = {"room": {"size": [3.0, 3.0]}}
ds = [scene_dict([cup("a", (0.55, 0.35), h=0.3), box("b", [0.06, 0.2, 0.3], at=(-0.5, 0.0))], **room),
      scene_dict([cup("c", (0.5, -0.3), r=0.03, h=0.25)], **room),
      scene_dict([box("d", [0.05, 0.05, 0.4], at=(0.58, 0.1)), cup("e", (-0.5, -0.3), r=0.02, h=0.25),
                  cup("f", (0.0, 0.0), h=0.2)], **room)]
specs = [parse_scene(d) for d in ds]
shapes = common_shapes([needed_shapes(s, cfg) for s in specs])
scenes = [build_scene(s, cfg, shapes) for s in specs]
params = from_physical({"pga_g": 0.6, "wind_speed_ms": 14.0}, base=init_params(cfg))
stacked = stack_scenes(scenes)
sharded = score_batch(stacked, params, cfg, fields)
d0 = jax.devices()[:1]  # each device's shard (rooms 0-1; room 2 and its padding copy) on one device
halves = [score_batch(stack_scenes(h), params, cfg, fields, devices=d0) for h in (scenes[:2], scenes[2:] * 2)]
single = {f: jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b[:1]]), halves[0][f], halves[1][f])
          for f in fields}
loop = [score_jit(s, params, cfg, fields) for s in scenes]
four = score_batch(stack_scenes(scenes + scenes[:1]), params, cfg, fields)
doc = {"n_devices": len(jax.devices()), "fields": {},
       "strategy": strategy(_vmapped(cfg, fields), stacked, params, rows=2)}
if sys.argv[3] == "1":
    one = score_batch(stack_scenes(scenes[:1]), params, cfg, fields)
    doc["one_room"] = {f: [list(one[f].p_fall.shape), len(one[f].p_fall.sharding.device_set),
                           np.asarray(one[f].p_fall).tolist()] for f in fields}
for f in fields:
    a, b = sharded[f], single[f]
    doc["fields"][f] = {
        "shape": list(a.p_fall.shape),
        "four_spec": list(four[f].p_fall.sharding.spec),
        "four_shards": sorted((s.device.id, s.data.shape[0]) for s in four[f].p_fall.addressable_shards),
        "four_first3": np.asarray(four[f].p_fall)[:3].tolist(),
        "sharded": {k: np.asarray(getattr(a, k)).tolist() for k in a._fields},
        "single": {k: np.asarray(getattr(b, k)).tolist() for k in b._fields},
        "loop": {k: np.stack([np.asarray(getattr(r[f], k)) for r in loop]).tolist() for k in a._fields},
    }
print("RESULT " + json.dumps(doc))
"""


def _two_devices(fields: str, sets: dict, one_room: bool = False) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    argv = [sys.executable, "-c", SCRIPT, fields, json.dumps(sets), str(int(one_room))]
    r = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and line, r.stderr[-3000:]
    return json.loads(line[0][len("RESULT "):])


def _check(doc: dict, fields: tuple[str, ...], how: str) -> None:
    assert doc["n_devices"] == 2
    assert doc["strategy"] == how
    for f in fields:
        d = doc["fields"][f]
        assert d["shape"][0] == 3, d["shape"]  # unpadded: 3 rooms in, 3 out (4 were scored)
        assert d["four_spec"] == ["scenes"] and d["four_shards"] == [[0, 2], [1, 2]], d
        for k, a in d["sharded"].items():
            a, b, ref = np.asarray(a), np.asarray(d["single"][k]), np.asarray(d["loop"][k])
            assert np.all(np.isfinite(a)), (f, k)
            if how == "per_device":  # the same compiled program on each device: bit for bit
                np.testing.assert_array_equal(a, b, err_msg=f"{f}.{k}: sharded vs one device")
            else:  # one shard_map program: XLA may fuse it differently from the plain vmap (seen: 1 ulp)
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7,
                                           err_msg=f"{f}.{k}: sharded vs one device")
            np.testing.assert_allclose(a, ref, rtol=1e-5, atol=1e-7, err_msg=f"{f}.{k}: sharded vs a loop")
        np.testing.assert_array_equal(d["four_first3"], d["sharded"]["p_fall"])
        p = np.asarray(d["sharded"]["p_fall"])
        assert p.max() > 1e-3, (f, p)  # something is at risk, so the comparison is not of zeros


def test_earthquake_and_wind_sharded_over_two_devices_equal_one_device():
    fields = ("earthquake", "wind")
    doc = _two_devices(",".join(fields), {"grid.voxel_size_m": 0.05}, one_room=True)
    _check(doc, fields, "spmd")
    for f in fields:  # one room on two devices: the one-device path, same numbers
        shape, n_dev, p = doc["one_room"][f]
        assert shape[0] == 1 and n_dev == 1
        np.testing.assert_allclose(p[0], doc["fields"][f]["single"]["p_fall"][0], rtol=1e-5, atol=1e-7)


@pytest.mark.slow
@pytest.mark.timeout(1500)  # compiles of the human field (sharded, one device, one room alone)
def test_human_field_sharded_over_two_devices_equals_one_device():
    """The human field runs on device (no host callback), so it is one shard_map program like the others."""
    doc = _two_devices("human", {"grid.voxel_size_m": 0.1, "human.n_sources": 8})
    _check(doc, ("human",), "spmd")


def test_a_field_with_a_host_callback_runs_on_each_device_bit_for_bit():
    """A registered field that calls the host (``jax.pure_callback``) is not one SPMD program (such a callback
    hung on two CPU devices) but the same jitted program dispatched to each device on its shard
    (``strategy`` "per_device"): the numbers equal one device's bit for bit, and the earthquake's (the
    callback is an identity on its tipping work) to float32 rounding."""
    doc = _two_devices("quake_host,earthquake", {"grid.voxel_size_m": 0.05})
    assert doc["strategy"] == "per_device"
    for f in ("quake_host", "earthquake"):
        d = doc["fields"][f]
        assert d["shape"][0] == 3 and d["four_shards"] == [[0, 2], [1, 2]], d
        for k, a in d["sharded"].items():
            np.testing.assert_array_equal(a, d["single"][k], err_msg=f"{f}.{k}: per device vs one device")
    np.testing.assert_allclose(doc["fields"]["quake_host"]["sharded"]["p_fall"],  # fused apart: 1 ulp allowed
                               doc["fields"]["earthquake"]["sharded"]["p_fall"], rtol=1e-6, atol=1e-7)
    assert max(map(max, doc["fields"]["quake_host"]["sharded"]["p_fall"])) > 1e-3


def test_pad_batch_repeats_the_last_scene_and_unpad_restores():
    tree = {"a": jnp.arange(6.0).reshape(3, 2), "b": jnp.array([1, 2, 3], jnp.int32)}
    p = pad_batch(tree, 2)
    assert batch_size(p) == 4
    np.testing.assert_array_equal(p["a"], [[0, 1], [2, 3], [4, 5], [4, 5]])
    np.testing.assert_array_equal(p["b"], [1, 2, 3, 3])
    assert p["b"].dtype == jnp.int32
    back = unpad(p, 3)
    for k in tree:
        np.testing.assert_array_equal(back[k], tree[k])
    assert pad_batch(tree, 3) is tree  # already a multiple: untouched
    assert batch_size(pad_batch(tree, 4)) == 4

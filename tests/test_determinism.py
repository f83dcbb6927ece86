"""Determinism: the same input gives byte-identical risk.json whether it is scored alone or in a folder batch
(where it is padded to the batch's largest scene), and the same run twice gives the same bytes."""
import json
import os
import subprocess
import sys

import pytest

from fallrisk_jax.cli import main

from .conftest import ROOT
from .helpers import ball, box, cup, scene_dict, write_scenes

# three sizes of grid and object table: "a" and "b" are padded to "c" (a 4 x 3 m room) in a batch
SCENES = {
    "a": scene_dict([cup("c", (0.55, 0.35))]),
    "b": scene_dict([cup("c", (0.0, 0.0)), cup("d", (0.3, 0.1), h=0.25, r=0.03)]),
    "c": scene_dict([box("bx", (0.1, 0.1, 0.3), (-0.5, 0.3)), ball("bl", (0.2, -0.2), r=0.05),
                     cup("e", (0.58, -0.3))], room={"size": [4.0, 3.0]}),
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    inp = tmp_path_factory.mktemp("in")
    write_scenes(inp, SCENES)
    return inp


def _score(src, out, fields):
    assert main(["score", str(src), "--out", str(out), "--field", fields, "--quiet"]) == 0


def test_batch_and_alone_give_identical_bytes(inputs, tmp_path):
    _score(inputs, tmp_path / "batch", "earthquake,wind")
    for k, d in SCENES.items():
        _score(inputs / f"{k}.json", tmp_path / "alone" / k, "earthquake,wind")
        b = (tmp_path / "batch" / k / "risk.json").read_bytes()
        assert [o["id"] for o in json.loads(b)["objects"]] == [o["name"] for o in d["objects"]]
        assert (tmp_path / "alone" / k / "risk.json").read_bytes() == b, f"{k}: batch and alone differ"


def test_the_same_run_twice_gives_identical_bytes(inputs, tmp_path):
    # the second run in a fresh process that compiles every program again (no persistent cache: a cache hit
    # would load the first run's executables and hide a compile that differs from one process to the next)
    _score(inputs, tmp_path / "one", "all")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the second run in a fresh process
    cmd = [sys.executable, "-m", "fallrisk_jax.cli", "score", str(inputs), "--out", str(tmp_path / "two"),
           "--field", "all", "--quiet"]
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    for k in SCENES:
        b = (tmp_path / "one" / k / "risk.json").read_bytes()
        assert set(json.loads(b)["objects"][0]["p_fall"]) == {"earthquake", "wind", "human"}
        assert (tmp_path / "two" / k / "risk.json").read_bytes() == b, f"{k}: two runs differ"


def test_human_field_batch_and_alone_agree(inputs, tmp_path):
    _score(inputs, tmp_path / "batch", "human")
    _score(inputs / "a.json", tmp_path / "alone", "human")
    b = (tmp_path / "batch" / "a" / "risk.json").read_bytes()
    assert (tmp_path / "alone" / "risk.json").read_bytes() == b


def test_batch_padding_adds_no_walkable_floor():
    """A scene padded for a batch walks on the same floor cells as alone; the padding is no floor."""
    import numpy as np

    from fallrisk_jax.config import load_config
    from fallrisk_jax.human.field import walkable_grid
    from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes
    from fallrisk_jax.scene.spec import parse_scene

    cfg = load_config(None, {})
    specs = {k: parse_scene(d) for k, d in SCENES.items()}
    sh = common_shapes([needed_shapes(s, cfg) for s in specs.values()])
    for k, spec in specs.items():
        alone = np.asarray(walkable_grid(build_scene(spec, cfg), cfg).walk)
        padded = np.asarray(walkable_grid(build_scene(spec, cfg, sh), cfg).walk)
        X, Y = alone.shape
        assert alone.any() and np.array_equal(padded[:X, :Y], alone), k
        assert not padded[X:].any() and not padded[:, Y:].any(), k

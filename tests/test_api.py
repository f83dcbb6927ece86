"""The public API of ``fallrisk_jax`` (its ``__init__``): the README's example, lazily imported names."""
import json
import subprocess
import sys

import numpy as np
import pytest

import fallrisk_jax as fr
from fallrisk_jax.engine.pipeline import score_jit
from fallrisk_jax.scene.spec import parse_scene

from .helpers import SHAPES, box, cup, scene_dict


def test_readme_example_matches_the_modules(tmp_path):
    d = scene_dict([box("book", (0.3, 0.2, 0.05)), cup("mug", at=(0.52, 0.0), r=0.03, h=0.2)])
    path = tmp_path / "room.json"
    path.write_text(json.dumps(d))
    cfg = fr.load_config(overrides={"earthquake.pga_g": 0.5})
    spec = fr.load_scene(path, cfg)
    assert [o.name for o in spec.objects] == ["book", "mug"]
    out = fr.score_jit(fr.build_scene(spec, cfg, SHAPES), fr.init_params(cfg), cfg, ("earthquake",))
    ref = score_jit(fr.build_scene(parse_scene(d), cfg, SHAPES), fr.init_params(cfg), cfg, ("earthquake",))
    np.testing.assert_array_equal(np.asarray(out["earthquake"].p_fall), np.asarray(ref["earthquake"].p_fall))
    # the mug near the table's edge moves at 0.5 g, the book in the middle less
    p = np.asarray(out["earthquake"].p_fall)[:2]
    assert p[1] > p[0]


def test_exports_are_the_real_objects():
    from fallrisk_jax.engine.params import Params
    from fallrisk_jax.fitting.calibrate import fit
    from fallrisk_jax.perception.pipeline import perceive

    assert fr.Params is Params and fr.fit is fit and fr.perceive is perceive
    assert set(fr.__all__) <= set(dir(fr))
    # the literal __all__ names exactly the lazy exports (and the version), each once
    assert sorted(fr.__all__) == sorted([*fr._EXPORTS, "__version__"])
    assert all(getattr(fr, n) is not None for n in fr.__all__)
    with pytest.raises(AttributeError):
        fr.no_such_name  # noqa: B018


def test_load_scene_refuses_a_missing_file(tmp_path):
    with pytest.raises(fr.InputError, match="no such file"):
        fr.load_scene(tmp_path / "missing.json")


def test_import_is_cheap():
    """``import fallrisk_jax`` loads neither jax nor scipy: the CLI's error paths and --version stay fast."""
    code = ("import sys, fallrisk_jax; "
            "print(sorted(m for m in ('jax', 'scipy', 'open3d') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"

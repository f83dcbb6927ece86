"""perceive = frame_stages (clean, normals, gravity and floor) + perceive_from_frame (the rest): the split
gives the same result, and a kept frame serves other settings of the later stages unchanged (what
scripts/tune_perception.py relies on)."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.perception import perceive
from fallrisk_jax.perception.config import PerceptionConfig
from fallrisk_jax.perception.io import load_input
from fallrisk_jax.perception.pipeline import frame_stages, perceive_from_frame

SCAN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans" / \
    "pcl_table_scene_lms400_1cm.pcd"


@pytest.mark.skipif(not SCAN.exists(), reason="needs ../shared/data/scans (real scans)")
def test_perceive_from_a_kept_frame_equals_perceive_and_leaves_the_frame_as_it_was():
    cloud = load_input(SCAN)
    cfg = PerceptionConfig()
    spec, seg = perceive(cloud, cfg)
    cl, fr, tm = frame_stages(cloud, cfg)
    n_warn, p0 = len(cl.warnings), fr.p.copy()
    other = replace(cfg, stab_neck_share=0.0, split_dz=0.04)
    perceive_from_frame(cl, fr, tm, other)  # another setting first: the frame must not keep anything of it
    spec2, seg2 = perceive_from_frame(cl, fr, tm, cfg)
    assert np.array_equal(seg.labels, seg2.labels)
    assert [o.com for o in spec.objects] == [o.com for o in spec2.objects]
    assert [s.z for s in spec.surfaces] == [s.z for s in spec2.surfaces]
    assert len(cl.warnings) == n_warn and np.array_equal(fr.p, p0)

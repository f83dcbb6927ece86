"""Physion towers import: 150 stimuli, stacks on object supports, heights consistent with the raw rows."""
import csv
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from fallrisk_jax.errors import InputError
from fallrisk_jax.physion.stimuli import load_physion, stack_gaps, tdw_to_ours

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "human" / "physion_towers"
pytestmark = pytest.mark.skipif(not (DATA / "human_by_stim.csv").exists(),
                                reason="needs ../shared/data/human/physion_towers (shared data not present)")

# measured on the 150 stimuli: every raw base equals the top of the block below to float precision (max 0.0)
TOL = 1e-6


@pytest.fixture(scope="module")
def stims():
    return load_physion(DATA)


@pytest.fixture(scope="module")
def raw():
    by = {}
    with (DATA / "geometry_objects.csv").open() as fh:
        for r in csv.DictReader(fh):
            if r["role"] != "placeholder_destroyed":
                by.setdefault(r["stim_name"], []).append(r)
    return by


def test_missing_folder_is_an_input_error(tmp_path):
    # no default folder inside the package: the caller names it, and a wrong one says what to give
    for folder, msg in ((None, "no Physion folder given"), (tmp_path / "nope", "not a folder"),
                        (tmp_path, "human_by_stim.csv: no such file")):
        with pytest.raises(InputError, match=msg) as e:
            load_physion(folder)
        assert "\n" not in str(e.value)


def test_150_stimuli_with_labels(stims):
    assert len(stims) == 150
    assert len({s.name for s in stims}) == 150
    with (DATA / "human_by_stim.csv").open() as fh:
        rows = {r["stim_name"]: r for r in csv.DictReader(fh)}
    for s in stims:
        r = rows[s.name]
        assert s.c == 86
        assert s.human_p_yes == pytest.approx(float(r["human_p_yes"]))
        # human_p_yes = correct if the outcome is True else 1 - correct
        assert s.human_p_yes == pytest.approx(s.correct if s.target_hit_zone_label else 1 - s.correct)
        assert s.push.frame == int(r["push_frame"])
        assert s.push.force == pytest.approx((float(r["push_force_x"]), float(r["push_force_z"]),
                                              float(r["push_force_y"])))


def test_stack_structure(stims):
    for s in stims:
        objs = s.spec.objects
        names = [o.name for o in objs]
        assert names[-1] == "target"
        assert objs[0].support == "zone"
        for below, above in itertools.pairwise(objs):
            assert above.support == below.name  # object-on-object support
        assert all(o.mass and o.mass > 0 for o in objs)


def test_heights_consistent(stims, raw):
    worst = 0.0
    for s in stims:
        gaps = stack_gaps(raw[s.name])
        worst = max(worst, float(np.abs(gaps).max()))
        # parsed stack: each base at the top of the one below, and the raw base heights are reproduced
        objs = s.spec.objects
        zone = s.spec.surface("zone")
        assert objs[0].center[2] - objs[0].size[2] / 2 == pytest.approx(zone.z, abs=TOL)
        for below, above in itertools.pairwise(objs):
            assert above.center[2] - above.size[2] / 2 == pytest.approx(below.center[2] + below.size[2] / 2,
                                                                         abs=TOL)
        for o, r in zip(objs, s.blocks, strict=True):
            p = tdw_to_ours([r["pos_x"], r["pos_y"], r["pos_z"]])
            assert o.center[0] == pytest.approx(p[0], abs=TOL) and o.center[1] == pytest.approx(p[1], abs=TOL)
            assert o.center[2] - o.size[2] / 2 == pytest.approx(p[2], abs=TOL)
            assert math.degrees(o.yaw) == pytest.approx(-float(r["rot_y_deg"]), abs=1e-6)
    assert worst <= TOL


def test_friction_choice(stims):
    dyn = load_physion(DATA, friction="dynamic")
    b0, d0 = stims[0].spec.objects[0], dyn[0].spec.objects[0]
    r = stims[0].blocks[0]
    assert b0.friction == pytest.approx(float(r["static_friction"]))
    assert d0.friction == pytest.approx(float(r["dynamic_friction"]))


def test_cone_and_pyramid_com_at_quarter_height(stims):
    n = 0
    for s in stims:
        for o in s.spec.objects:
            base = o.center[2] - o.size[2] / 2
            frac = (o.com[2] - base) / o.size[2]
            if o.kind in ("cone", "pyramid"):
                assert frac == pytest.approx(0.25, abs=1e-9)
                n += 1
            else:
                assert frac == pytest.approx(0.5, abs=1e-9)
    assert n == 44  # 39 cone and 5 pyramid caps

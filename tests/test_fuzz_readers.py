"""The readers' contract under damaged files: ``load_input`` / ``read_input`` return a result or raise a
one-line ``InputError``; never another exception, a hang, an interpreter crash, or an allocation of what a
header claims.

Each file is read in a child interpreter (``strategies_files.ReaderWorker``: 3 GiB address space, 5 s per
file), so a crash in Open3D's C++ or a reader that believes a header's 10^12 points fails that one example.
The valid seeds are generated in ``strategies_files``; hypothesis damages them (truncation, bit flips, wrong
counts, damaged header keywords, NaN/inf values, non-UTF-8 bytes; structure-aware edits of the scene JSON and
the RGB-D intrinsics). The regression cases below pin each bug the fuzz found, without hypothesis.
"""
from __future__ import annotations

import copy
import io
import json
import shutil
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.io import PointCloud, load_input
from fallrisk_jax.scene.spec import MAX_STACK, parse_scene
from tests import strategies_files as S

EXAMPLES = {"ply": 200, "pcd": 150, "xyz": 80, "npy": 100, "json": 100, "mesh": 300, "rgbd": 100}


@pytest.fixture(scope="module")
def worker():
    w = S.ReaderWorker()
    yield w
    w.close()


def _contract(r: dict, what: str) -> None:
    assert r["kind"] in ("ok", "InputError"), \
        f"{what}: {r['kind']} {r.get('type', '')}\n{r.get('detail', '')}"
    if r["kind"] == "InputError":
        assert r["msg"] and "\n" not in r["msg"], f"{what}: the message is not one line: {r['msg']!r}"


# ----------------------------------------------------------------------------------------------------------
# the seeds are valid (else the fuzz would damage garbage)
# ----------------------------------------------------------------------------------------------------------


def _cloud(folder, fmt, suffix, data) -> PointCloud:
    c = load_input(S.write_case(folder, fmt, suffix, data))
    assert isinstance(c, PointCloud)
    return c


def test_seeds_read_back(tmp_path):
    ref = S._points(24)
    for binary in (False, True):
        for colour in (False, True):
            c = _cloud(tmp_path / "a", "ply", ".ply", S.ply_bytes(binary, colour))
            np.testing.assert_allclose(c.points, ref, atol=1e-5)
            assert (c.colors is not None) == colour and c.frame_hint == "z_up"
            if colour:
                assert c.colors is not None
                np.testing.assert_allclose(c.colors, S._colours(24) / 255.0)
    keep = [i for i in range(24) if i % 5]  # every 5th point of the organised PCD is NaN
    for binary in (False, True, "compressed"):
        for colour in (False, True):
            c = _cloud(tmp_path / "b", "pcd", ".pcd", S.pcd_bytes(binary, colour))
            np.testing.assert_allclose(c.points, ref[keep], atol=1e-5)
            assert c.frame_hint == "camera" and c.viewpoints is not None and c.viewpoints.shape == (1, 3)
            if colour:
                assert c.colors is not None
                np.testing.assert_allclose(c.colors, S._colours(24)[keep] / 255.0)
    for suffix, data in S.SEEDS["xyz"]:
        np.testing.assert_allclose(_cloud(tmp_path / "c", "xyz", suffix, data).points, ref, atol=1e-5)
    for suffix, data in S.SEEDS["npy"]:
        assert len(_cloud(tmp_path / "d", "npy", suffix, data)) == 24
    spec = load_input(S.write_case(tmp_path / "e", "json", ".json", S.scene_bytes()))
    assert not isinstance(spec, PointCloud)
    assert [o.name for o in spec.objects] == [o["name"] for o in S.SCENE["objects"]]
    for suffix, data in S.SEEDS["mesh"]:
        c = _cloud(tmp_path / "f", "mesh", suffix, data)
        np.testing.assert_allclose(np.ptp(c.points, axis=0), [1.0, 0.5, 0.2], atol=1e-3)
    c = _cloud(tmp_path / "g", "rgbd", "depth.png", S.rgbd_files()["depth.png"])
    assert len(c) == 47 and c.colors is not None and np.isclose(c.points[:, 2].max(), 1.5)


# ----------------------------------------------------------------------------------------------------------
# the fuzz
# ----------------------------------------------------------------------------------------------------------


def _fuzz(fmt: str, api: str = "load_input"):
    @settings(max_examples=EXAMPLES[fmt], derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                     HealthCheck.data_too_large])
    @given(case=S.damaged(fmt))
    def run(worker, tmp_path, case):
        suffix, data = case
        shutil.rmtree(tmp_path / "case", ignore_errors=True)
        path = S.write_case(tmp_path / "case", fmt, suffix, data)
        _contract(worker.read(path, api), f"{api} of damaged {fmt} {suffix} {data[:200]!r}")

    return run


test_fuzz_ply = _fuzz("ply")
test_fuzz_pcd = _fuzz("pcd")
test_fuzz_xyz = _fuzz("xyz")
test_fuzz_npy = _fuzz("npy")
test_fuzz_scene_json = _fuzz("json")
test_fuzz_scene_json_read_input = _fuzz("json", "read_input")
test_fuzz_mesh = _fuzz("mesh")
test_fuzz_rgbd = _fuzz("rgbd")


# ----------------------------------------------------------------------------------------------------------
# regressions: every input the fuzz broke, and the boundary the fix must keep
# ----------------------------------------------------------------------------------------------------------
PLY_A, PLY_B = S.ply_bytes(False, True), S.ply_bytes(True, True)
PCD_A, PCD_B, PCD_C = S.pcd_bytes(False), S.pcd_bytes(True), S.pcd_bytes("compressed", True)


def _scene(**top) -> bytes:
    d = copy.deepcopy(S.SCENE)
    d.update(top)
    return json.dumps(d).encode()


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _compressed_sizes(data: bytes, compressed: int, uncompressed: int) -> bytes:
    i = data.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    return data[:i] + struct.pack("<2I", compressed, uncompressed) + data[i + 8:]


OBJ = S.obj_bytes()
INTR = json.loads(S.rgbd_files()["intrinsics.json"])
BIG = 10 ** 400

# (name, format, suffix, bytes, expected: an InputError message part, or "ok")
REGRESSIONS = [
    ("json non-UTF-8 byte", "json", ".json", S.scene_bytes().replace(b'"name"', b'"na\xffme"', 1),
     "not UTF-8"),
    ("json int beyond float", "json", ".json", _scene(defaults={"density": BIG}), "finite number"),
    ("json floor a string", "json", ".json", _scene(floor="x"), '"floor" must be an object'),
    ("json floor a list", "json", ".json", _scene(floor=[1]), '"floor" must be an object'),
    ("json 5000 digits", "json", ".json", _scene(name="x").replace(b"700", b"7" * 5000), "not valid JSON"),
    ("json nested 1e5 deep", "json", ".json", b"[" * 100000 + b"]" * 100000, "nested too deeply"),
    ("npy header brace lost", "npy", ".npy", S.npy_bytes().replace(b"}", b" ", 1), "TokenError"),
    ("npy header truncated", "npy", ".npy", S.npy_bytes()[:60], "not a readable"),
    ("npy 10^12 rows", "npy", ".npy", S.npy_bytes().replace(b"(24, 3), }", b"(1000000000000, 3), }"),
     "not a readable"),
    ("npz member header damaged", "npy", ".npz",
     S.npz_bytes().replace(b"points.npy", b"points.npx", 1), "not a readable .npz"),
    ("npy of bytes", "npy", ".npy", S.npy_bytes().replace(b"<f8", b"|S8"), "not numbers"),
    ("npy of void", "npy", ".npy", S.npy_bytes().replace(b"<f8", b"|V8"), "not numbers"),
    ("npz of strings", "npy", ".npz", _npz(points=np.array(["a"] * 6).reshape(2, 3)), "not numbers"),
    ("npz colours of 7 values", "npy", ".npz", _npz(points=S._points(), colors=np.ones(7)), "ok"),
    ("npy NaN colours", "npy", ".npy", _npy(np.c_[S._points(), np.full((24, 3), np.nan)]), "ok"),
    ("pcd VIEWPOINT x", "pcd", ".pcd", PCD_A.replace(b"VIEWPOINT 0", b"VIEWPOINT x"), "ok"),
    ("pcd VIEWPOINT one number", "pcd", ".pcd", PCD_A.replace(b"VIEWPOINT 0 0 0", b"VIEWPOINT 0\n0 0"), "ok"),
    ("pcd ascii POINTS 240", "pcd", ".pcd", PCD_A.replace(b"POINTS 24", b"POINTS 240"), "holds fewer"),
    ("pcd binary POINTS 25", "pcd", ".pcd", PCD_B.replace(b"POINTS 24", b"POINTS 25"), "holds fewer"),
    ("pcd POINTS 10^12", "pcd", ".pcd", PCD_B.replace(b"POINTS 24", b"POINTS 1000000000000"), "holds fewer"),
    ("pcd ascii truncated", "pcd", ".pcd", PCD_A[:-20], "holds fewer"),
    ("pcd POINTS 23 of 24", "pcd", ".pcd", PCD_B.replace(b"POINTS 24", b"POINTS 23"), "ok"),
    ("pcd POINTS empty", "pcd", ".pcd", PCD_B.replace(b"WIDTH 6", b"WIDTH ").replace(b"HEIGHT 4", b"HEIGHT ")
     .replace(b"POINTS 24", b"POINTS "), "no POINTS count"),
    ("pcd DATA not at a line start", "pcd", ".pcd", PCD_A.replace(b"\nDATA ascii", b"\n# DATA ascii"),
     "no DATA line"),
    ("pcd binary read as compressed", "pcd", ".pcd", PCD_B.replace(b"DATA binary", b"DATA binary_compressed"),
     "compressed data does not hold"),
    ("pcd compressed size flipped", "pcd", ".pcd", _compressed_sizes(PCD_C, 2 ** 31, 2 ** 31),
     "compressed data does not hold"),
    ("pcd uncompressed size wrong", "pcd", ".pcd", _compressed_sizes(PCD_C, len(PCD_C) - 300, 4 * 4 * 25),
     "compressed data does not hold"),
    ("ply ascii vertex 240", "ply", ".ply", PLY_A.replace(b"vertex 24", b"vertex 240"), "holds fewer"),
    ("ply binary vertex 25", "ply", ".ply", PLY_B.replace(b"vertex 24", b"vertex 25"), "holds fewer"),
    ("ply vertex 10^12", "ply", ".ply", PLY_A.replace(b"vertex 24", b"vertex 1000000000000"), "holds fewer"),
    ("ply binary truncated", "ply", ".ply", PLY_B[:-5], "holds fewer"),
    ("ply ascii last row cut", "ply", ".ply", PLY_A[:PLY_A.rindex(b" ", 0, len(PLY_A) - 2)] + b"\n",
     "holds fewer"),
    ("ply vertex 23 of 24", "ply", ".ply", PLY_B.replace(b"vertex 24", b"vertex 23"), "ok"),
    ("ply vertex count 14717342e3", "ply", ".ply", PLY_B.replace(b"vertex 24", b"vertex 14717342e3"),
     "no vertices"),
    ("ply property with a CR", "ply", ".ply", PLY_B.replace(b"float z", b"float \rz"), "ok"),
    ("ply face beyond the vertices", "mesh", ".ply", S.ply_mesh_bytes().replace(b"3 0 1 3", b"3 0 1 40"),
     "corrupt mesh"),
    ("ply face index -1", "mesh", ".ply", S.ply_mesh_bytes().replace(b"3 0 1 3", b"3 0 1 -1"),
     "corrupt mesh"),
    ("obj vertex line split", "mesh", ".obj", OBJ.replace(b"v 0.0 0.5 0.0", b"v 0.0\n 0.5 0.0"),
     "corrupt mesh"),
    ("rgbd fx 10^400", "rgbd", "intrinsics.json", json.dumps(dict(INTR, fx=BIG)).encode(), "needs numbers"),
    ("rgbd intrinsics nested", "rgbd", "intrinsics.json", b"[" * 100000, "needs numbers"),
]


@pytest.mark.parametrize("name, fmt, suffix, data, expected", REGRESSIONS, ids=[r[0] for r in REGRESSIONS])
def test_regression(worker, tmp_path, name, fmt, suffix, data, expected):
    r = worker.read(S.write_case(tmp_path / "case", fmt, suffix, data))
    _contract(r, name)
    if expected == "ok":
        assert r["kind"] == "ok", f"{name}: refused a file it can read: {r.get('msg')}"
    else:
        assert r["kind"] == "InputError" and expected in r["msg"], f"{name}: {r}"
    if name in ("npz colours of 7 values", "npy NaN colours"):
        assert r["n"] == 24 and not r["colors"]  # unusable colours are dropped, the points kept
    if name.startswith("pcd VIEWPOINT"):
        assert r["n"] == 19 and not r["viewpoints"]
    if name.endswith("23 of 24"):
        assert r["n"] == (23 if fmt == "ply" else 18)  # the header's count; 5 of the PCD's 23 are NaN


@pytest.mark.parametrize("reverse", [False, True])
def test_stack_depth_is_bounded_in_either_order(reverse):
    def chain(n):
        def box(i, support):
            return {"name": f"o{i}", "shape": "box", "size": [0.1] * 3, "support": support}

        objs = [box(0, "floor")] + [box(i, f"o{i - 1}") for i in range(1, n)]
        return {"objects": objs[::-1] if reverse else objs}

    top = parse_scene(chain(MAX_STACK)).objects[0 if reverse else -1]
    assert np.isclose(top.center[2], 0.1 * MAX_STACK - 0.05)  # the boundary stack reads, heights add up
    for n in (MAX_STACK + 1, 3000):  # 3000 recursed past Python's limit: RecursionError
        with pytest.raises(InputError, match="stack of more than"):
            parse_scene(chain(n))

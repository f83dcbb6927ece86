"""Valid seed files (small, generated here) and hypothesis strategies that damage them, for the reader fuzz.

Also the sandbox the fuzz runs readers in: :class:`ReaderWorker` keeps one child interpreter that reads files
with ``load_input`` (or ``read_input``) and answers per file, so a reader that crashes the interpreter
(Open3D is C++), hangs, or allocates what a header claims is seen as a failure of that one input, not of the
test run. Run as a script, this module is that child.
"""
from __future__ import annotations

import json
import os
import re
import select
import struct
import subprocess
import sys
from io import BytesIO
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
TIME_LIMIT_S = 5.0  # per file
MEMORY_LIMIT = 3 << 30  # address space of the child: a reader that believes a header's 10^12 points fails

# ----------------------------------------------------------------------------------------------------------
# valid seeds
# ----------------------------------------------------------------------------------------------------------


def _points(n: int = 24, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-1.0, -1.0, 0.0], [1.0, 1.0, 1.5], size=(n, 3))


def _colours(n: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(n, 3))


def _text_rows(pts: np.ndarray, cols: np.ndarray | None) -> str:
    """``x y z [r g b]`` lines."""
    rows = [" ".join(f"{v:.5f}" for v in p) for p in pts]
    if cols is not None:
        rows = [r + " " + " ".join(map(str, c)) for r, c in zip(rows, cols, strict=True)]
    return "\n".join(rows) + "\n"


def ply_bytes(binary: bool, colour: bool, n: int = 24) -> bytes:
    pts, cols = _points(n), _colours(n)
    head = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", "comment z up, metres",
            f"element vertex {n}", "property float x", "property float y", "property float z"]
    if colour:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    head.append("end_header")
    out = ("\n".join(head) + "\n").encode()
    if binary:
        for i in range(n):
            out += struct.pack("<3f", *pts[i]) + (struct.pack("<3B", *cols[i]) if colour else b"")
    else:
        out += _text_rows(pts, cols if colour else None).encode()
    return out


def _lzf_literal(raw: bytes) -> bytes:
    """LZF "compression" that stores literal runs only (a control byte ``len - 1`` < 32, then the bytes)."""
    return b"".join(bytes([len(raw[i:i + 32]) - 1]) + raw[i:i + 32] for i in range(0, len(raw), 32))


def pcd_bytes(binary: bool | str, colour: bool = False, width: int = 6, height: int = 4) -> bytes:
    """An organised PCD (``HEIGHT > 1``) with a NaN row, as a depth sensor writes it; ``binary`` is False,
    True or "compressed" (PCL's binary_compressed: the fields one after another, LZF, behind two sizes)."""
    n = width * height
    pts = _points(n).astype(np.float32)
    pts[::5] = np.nan
    cols = _colours(n)
    rgb = ((cols[:, 0] << 16) | (cols[:, 1] << 8) | cols[:, 2]).astype(np.uint32)
    fields = "x y z rgb" if colour else "x y z"
    k = 4 if colour else 3
    kind = "binary_compressed" if binary == "compressed" else "binary" if binary else "ascii"
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            f"FIELDS {fields}\nSIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\n"
            f"COUNT {' '.join(['1'] * k)}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
            f"POINTS {n}\nDATA {kind}\n").encode()
    if binary == "compressed":
        raw = pts[:, 0].tobytes() + pts[:, 1].tobytes() + pts[:, 2].tobytes()
        raw += rgb.astype("<u4").tobytes() if colour else b""
        lzf = _lzf_literal(raw)
        return head + struct.pack("<2I", len(lzf), len(raw)) + lzf
    if binary:
        if colour:
            rec = np.zeros(n, dtype=[("p", "<f4", 3), ("c", "<f4")])
            rec["p"], rec["c"] = pts, rgb.view(np.float32)
            return head + rec.tobytes()
        return head + pts.astype("<f4").tobytes()
    rows = []
    for i in range(n):
        vals = ["nan" if not np.isfinite(v) else f"{v:.5f}" for v in pts[i]]
        if colour:
            vals.append(f"{rgb.view(np.float32)[i]:.9g}")
        rows.append(" ".join(vals))
    return head + ("\n".join(rows) + "\n").encode()


def xyz_bytes(colour: bool, count_line: bool = False, n: int = 24) -> bytes:
    pts, cols = _points(n), _colours(n)
    return ((f"{n}\n" if count_line else "") + _text_rows(pts, cols if colour else None)).encode()


def npy_bytes(shape: tuple[int, ...] = (24, 3)) -> bytes:
    a = np.random.default_rng(2).uniform(-1, 1, size=shape)
    buf = BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def npz_bytes() -> bytes:
    buf = BytesIO()
    np.savez(buf, points=_points(), colors=_colours(24) / 255.0)
    return buf.getvalue()


_BOX_V = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 0.5) for z in (0.0, 0.2)])
_BOX_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                   [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # a 1 x 0.5 x 0.2 m box, 12 triangles


def obj_bytes() -> bytes:
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in _BOX_V)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in _BOX_F)).encode()


def stl_bytes() -> bytes:
    out = b"\0" * 80 + struct.pack("<I", len(_BOX_F))
    for f in _BOX_F:
        out += struct.pack("<3f", 0, 0, 0) + _BOX_V[f].astype("<f4").tobytes() + b"\0\0"
    return out


def ply_mesh_bytes() -> bytes:
    head = ("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 12\nproperty list uchar int vertex_indices\nend_header\n")
    return (head + "".join(f"{x} {y} {z}\n" for x, y, z in _BOX_V)
            + "".join(f"3 {a} {b} {c}\n" for a, b, c in _BOX_F)).encode()


def png_bytes(a: np.ndarray) -> bytes:
    from PIL import Image

    buf = BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def rgbd_files() -> dict[str, bytes]:
    """A 8 x 6 depth frame (uint16 millimetres, a hole), its colour and intrinsics."""
    depth = np.full((6, 8), 1500, dtype=np.uint16)
    depth[2:4, 3:5] = 900
    depth[0, 0] = 0
    colour = _colours(48).reshape(6, 8, 3).astype(np.uint8)
    return {"depth.png": png_bytes(depth), "color.png": png_bytes(colour),
            "intrinsics.json": json.dumps({"fx": 5.0, "fy": 5.0, "cx": 4.0, "cy": 3.0, "depth_scale": 1000.0})
            .encode()}


SCENE = {
    "name": "fuzz", "defaults": {"density": 700, "friction": 0.6}, "floor": {"friction": 0.5},
    "room": {"size": [6.0, 5.0]},
    "furniture": [
        {"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [1.2, 0.8], "height": 0.75},
        {"name": "shelf", "type": "shelf", "pos": [2.0, 0.0], "yaw_deg": 90, "size": [0.8, 0.3, 1.6],
         "boards": [0.4, 0.8, 1.2], "back": True},
        {"name": "chair", "type": "chair", "pos": [0.0, 1.0], "size": [0.45, 0.45], "seat_height": 0.45},
        {"name": "crate", "type": "box", "pos": [-2.0, 0.0], "size": [0.5, 0.5, 0.4], "open_sides": ["-y"]},
    ],
    "objects": [
        {"name": "cup", "shape": "cylinder", "radius": 0.04, "height": 0.1, "support": "table",
         "at": [0.3, 0.1]},
        {"name": "book", "shape": "box", "size": [0.2, 0.15, 0.04], "support": "shelf/1", "yaw_deg": 10},
        {"name": "vase", "shape": "cylinder", "radius": 0.05, "height": 0.2, "support": "book", "mass": 0.8},
        {"name": "ball", "shape": "sphere", "radius": 0.1, "support": "floor", "at": [1.0, -1.0]},
        {"name": "box", "shape": "box", "size": [0.1, 0.1, 0.1], "support": "chair", "friction": 0.3,
         "density": 500, "cd": 1.0},
    ],
}


def scene_bytes() -> bytes:
    return json.dumps(SCENE, indent=1).encode()


# (suffix, bytes) of every valid seed, by format
SEEDS: dict[str, list[tuple[str, bytes]]] = {
    "ply": [(".ply", ply_bytes(b, c)) for b in (False, True) for c in (False, True)],
    "pcd": [(".pcd", pcd_bytes(b, c)) for b in (False, True, "compressed") for c in (False, True)],
    "xyz": [(".xyz", xyz_bytes(False)), (".xyzrgb", xyz_bytes(True)), (".pts", xyz_bytes(True, True)),
            (".txt", xyz_bytes(False))],
    "npy": [(".npy", npy_bytes((24, 3))), (".npy", npy_bytes((4, 6, 3))), (".npy", npy_bytes((24, 6))),
            (".npz", npz_bytes())],
    "json": [(".json", scene_bytes())],
    "mesh": [(".obj", obj_bytes()), (".stl", stl_bytes()), (".ply", ply_mesh_bytes())],
    # one file of the folder is damaged; the intrinsics (the part a person edits) twice as often as each image
    "rgbd": [(name, rgbd_files()[name])
             for name in ("intrinsics.json", "intrinsics.json", "depth.png", "color.png")],
}

# ----------------------------------------------------------------------------------------------------------
# mutations
# ----------------------------------------------------------------------------------------------------------
COUNT_RE = {  # the header fields that say how much data follows
    "ply": rb"(element vertex )(\d+)",
    "pcd": rb"((?:POINTS|WIDTH|HEIGHT) )(\d+)",
    "npy": rb"('shape': )(\([^)]*\))",
}
HEADER_END = {"ply": b"end_header\n", "pcd": b"DATA "}
BAD_COUNTS = [b"0", b"1", b"-1", b"23", b"25", b"240", b"1000000000000", b"18446744073709551616",
              b"9" * 40, b"1e3", b"x", b""]
BAD_SHAPES = [b"()", b"(72,)", b"(24, 2)", b"(24, 1)", b"(3, 24)", b"(0, 3)", b"(24, 3, 1)", b"(2, 4, 3, 3)",
              b"(1000000000000, 3)", b"(-1, 3)", b"(24, 3", b"[24, 3]", b"(24.0, 3)", b"(2**70, 3)"]
BAD_NUMBERS = [b"nan", b"NaN", b"inf", b"-inf", b"1e309", b"-1e400", b"1" * 400, b"0x1p3", b"--1", b"1e",
               b"\xff\xfe", b"\x00", b"1,5", b"1_0"]
ODD_BYTES = [b"\x00", b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\r", b"\n", b"\t", b"\x1a", b"\xef\xbb\xbf",
             b"\x85", "\u2028".encode("utf-8")]


def _header_len(fmt: str, data: bytes) -> int:
    end = HEADER_END.get(fmt)
    if end is None or end not in data:
        return len(data)
    i = data.index(end) + len(end)
    return i if fmt == "ply" else (data.find(b"\n", i) + 1 or len(data))  # after the DATA line


@st.composite
def _one_mutation(draw, fmt: str, data: bytes) -> bytes:
    kinds = ["truncate", "flip", "odd", "splice", "delete"]
    if fmt in COUNT_RE:
        kinds += ["count", "count"] + (["keyword", "nanbody"] if fmt in HEADER_END else [])
    if fmt in ("xyz", "ply", "pcd", "mesh"):
        kinds += ["number"]
    kind = draw(st.sampled_from(kinds))
    n = len(data)
    if kind == "truncate":
        return data[:draw(st.integers(0, n - 1))]
    if kind == "flip":
        i, b = draw(st.integers(0, n - 1)), draw(st.integers(0, 7))
        return data[:i] + bytes([data[i] ^ (1 << b)]) + data[i + 1:]
    if kind == "odd":
        i = draw(st.integers(0, n))
        return data[:i] + draw(st.sampled_from(ODD_BYTES)) + data[i:]
    if kind == "splice":
        i = draw(st.integers(0, n))
        j = draw(st.integers(i, min(n, i + 64)))
        return data[:i] + draw(st.binary(max_size=32)) + data[j:]
    if kind == "delete":
        i = draw(st.integers(0, n - 1))
        return data[:i] + data[draw(st.integers(i + 1, min(n, i + 64))):]
    if kind == "count":
        hits = list(re.finditer(COUNT_RE[fmt], data))
        if not hits:  # an earlier damage took the count away
            return data
        m = draw(st.sampled_from(hits))
        if fmt == "npy":  # a new shape, the header's space padding adjusted to keep its length
            new = draw(st.sampled_from(BAD_SHAPES))
            pad = len(new) - len(m.group(2))
            out = data[:m.start(2)] + new + data[m.end(2):]
            end = out.index(b"\n") if b"\n" in out else len(out)
            if 0 < pad < end and out[end - pad:end] == b" " * pad:
                out = out[:end - pad] + out[end:]
            elif pad < 0:
                out = out[:end] + b" " * -pad + out[end:]
            return out
        new = draw(st.sampled_from(BAD_COUNTS) | st.integers(0, 10 ** 13).map(lambda v: str(v).encode()))
        return data[:m.start(2)] + new + data[m.end(2):]
    if kind == "keyword":  # damage one header line: drop it, duplicate it, or garble one of its words
        h = _header_len(fmt, data)
        lines = data[:h].split(b"\n")
        k = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup", "garble"]))
        if op == "drop":
            lines.pop(k)
        elif op == "dup":
            lines.insert(k, lines[k])
        else:
            words = lines[k].split(b" ")
            w = draw(st.integers(0, len(words) - 1))
            words[w] = draw(st.sampled_from([b"", b"X", b"vertex", b"face", b"list", b"double", b"ascii",
                                             b"binary", b"binary_compressed", b"binary_big_endian", b"U",
                                             b"I", b"8", b"rgb", b"-1", b"0"]))
            lines[k] = b" ".join(words)
        return b"\n".join(lines) + data[h:]
    if kind == "nanbody":  # overwrite a float of the body with NaN/inf
        h = _header_len(fmt, data)
        if h >= n - 4:
            return data
        i = draw(st.integers(h, n - 4))
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf, 3e38]))
        return data[:i] + struct.pack("<f", value) + data[i + 4:]
    # "number": replace one number token with a bad one
    hits = list(re.finditer(rb"-?\d+(?:\.\d+)?", data))
    if not hits:
        return data
    m = draw(st.sampled_from(hits))
    return data[:m.start()] + draw(st.sampled_from(BAD_NUMBERS)) + data[m.end():]


EXTREMES = [10 ** 400, -10 ** 400, float("nan"), float("inf"), 0, -1, True, None, "5", [], {}, [5.0]]
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 400, 10 ** 400) | st.floats(allow_nan=True)
    | st.sampled_from([0, -1, 0.0, 1e-300, 1e308, "", "floor", "table", "shelf/9", "box", "sphere", "+x",
                       "\n"])
    | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=3),
    max_leaves=8)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


@st.composite
def _json_mutation(draw) -> bytes:
    """Structure-aware: replace, delete or add one value anywhere in the valid scene."""
    import copy

    d = copy.deepcopy(SCENE)
    paths = list(_paths(d))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["set", "delete", "add"]))
        if not path:
            if op == "set":
                d = draw(JSON_VALUES)
                break
            continue
        parent = d
        try:
            for k in path[:-1]:
                parent = parent[k]
            if op == "set":
                parent[path[-1]] = draw(JSON_VALUES)
            elif op == "delete":
                del parent[path[-1]]
            elif isinstance(parent, dict):
                key = draw(st.sampled_from(["kind", "mass", "yaw_deg", "boards", "back", "open_sides", "at",
                                            "friction", "floor", "room", "defaults", "zz"]))
                parent[key] = draw(JSON_VALUES)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed this path
    return json.dumps(d, allow_nan=True).encode()


@st.composite
def damaged(draw, fmt: str) -> tuple[str, bytes]:
    """A seed of ``fmt`` with one to three damages; suffix and bytes."""
    suffix, data = draw(st.sampled_from(SEEDS[fmt]))
    if fmt == "json" and draw(st.booleans()):
        data = draw(_json_mutation())
    if suffix == "intrinsics.json" and draw(st.booleans()):  # one intrinsic becomes any JSON value
        d = json.loads(data)
        d[draw(st.sampled_from(sorted(d)))] = draw(st.sampled_from(EXTREMES) | JSON_VALUES)
        return suffix, json.dumps(d).encode()
    for _ in range(draw(st.integers(1, 3))):
        if data:
            data = draw(_one_mutation(fmt, data))
    return suffix, data


def write_case(folder: Path, fmt: str, suffix: str, data: bytes) -> Path:
    """Write a damaged case; an RGB-D case is a folder whose other files are the valid seeds."""
    if fmt == "rgbd":
        folder.mkdir(exist_ok=True)
        for name, good in rgbd_files().items():
            (folder / name).write_bytes(data if name == suffix else good)
        return folder
    p = folder.with_suffix(suffix)
    p.write_bytes(data)
    return p


# ----------------------------------------------------------------------------------------------------------
# the sandbox
# ----------------------------------------------------------------------------------------------------------


class ReaderWorker:
    """One child interpreter that reads files on request; restarted after it crashes or overruns its time."""

    def __init__(self, time_limit: float = TIME_LIMIT_S):
        self.time_limit = time_limit
        self.proc: subprocess.Popen | None = None

    def _start(self) -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen([sys.executable, "-u", __file__], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                                     cwd=str(ROOT))
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # the child says "ready" once its imports are done
        if line.strip() != b"ready":
            raise RuntimeError(f"the reader worker did not start ({line!r})")

    def read(self, path: Path, api: str = "load_input", limit: float | None = None) -> dict:
        """``{"kind": "ok" | "InputError" | "exception" | "crash" | "timeout", ...}`` for one file."""
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        proc = self.proc
        assert proc is not None and proc.stdin is not None and proc.stdout is not None
        proc.stdin.write((json.dumps({"path": str(path), "api": api}) + "\n").encode())
        proc.stdin.flush()
        ready, _, _ = select.select([proc.stdout], [], [], limit or self.time_limit)
        if not ready:
            self.close()
            return {"kind": "timeout", "detail": f"no answer in {limit or self.time_limit} s"}
        line = proc.stdout.readline()
        if not line:
            rc = proc.wait()
            self.proc = None
            return {"kind": "crash", "detail": f"the interpreter died (exit status {rc})"}
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


def _check_cloud(c) -> str | None:
    """What is wrong with a returned PointCloud, or None."""
    pts = np.asarray(c.points)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        return f"points have shape {pts.shape}"
    if not np.isfinite(pts).all():
        return "points hold NaN/inf"
    if c.colors is not None:
        cols = np.asarray(c.colors)
        if cols.shape != pts.shape or not np.isfinite(cols).all() or cols.min() < 0 or cols.max() > 1:
            return f"colours of shape {cols.shape} outside [0, 1]"
    if c.viewpoints is not None and (np.ndim(c.viewpoints) != 2 or np.shape(c.viewpoints)[1] != 3):
        return f"viewpoints have shape {np.shape(c.viewpoints)}"
    return None


def _serve() -> None:
    import resource
    import traceback
    import warnings

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    warnings.simplefilter("ignore")
    import open3d  # noqa: F401  (loaded once, before the limit bites and the first file)
    import trimesh  # noqa: F401

    from fallrisk_jax.errors import InputError
    from fallrisk_jax.inputs import read_input
    from fallrisk_jax.perception.io import PointCloud, load_input

    out = os.fdopen(os.dup(1), "wb")  # answers go here; what Open3D's C++ prints (fd 1) goes to stderr
    os.dup2(2, 1)
    out.write(b"ready\n")
    out.flush()
    for line in sys.stdin.buffer:
        req = json.loads(line)
        try:
            res = (read_input if req["api"] == "read_input" else load_input)(req["path"])
            bad = _check_cloud(res) if isinstance(res, PointCloud) else None
            ans: dict[str, object] = ({"kind": "bad result", "detail": bad} if bad
                                      else {"kind": "ok", "type": type(res).__name__})
            if isinstance(res, PointCloud):
                ans.update(n=len(res.points), colors=res.colors is not None,
                           viewpoints=res.viewpoints is not None)
        except InputError as e:
            ans = {"kind": "InputError", "msg": str(e)}
        except BaseException as e:  # noqa: BLE001  (anything else breaks the contract: report it)
            ans = {"kind": "exception", "type": type(e).__name__,
                   "detail": "".join(traceback.format_exception(e))[-1500:]}
        out.write((json.dumps(ans) + "\n").encode())
        out.flush()


if __name__ == "__main__":
    _serve()

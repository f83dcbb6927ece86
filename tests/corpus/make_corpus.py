"""Write the corpus of small bad inputs into a folder: ``python tests/corpus/make_corpus.py FOLDER``.

Every file is built here (nothing binary is committed); ``tests/corpus/cases.py`` says which command gets
which file and the keywords of the one ``error:`` line it must print.
"""
from __future__ import annotations

import json
import struct
import sys
import zlib
from pathlib import Path

import numpy as np

TABLE = {"name": "table", "type": "table", "pos": [0.0, 0.0], "size": [1.2, 0.8], "height": 0.75}
GOOD = {"name": "room", "furniture": [TABLE], "objects": [
    {"name": "mug", "shape": "cylinder", "radius": 0.04, "height": 0.1, "support": "table", "at": [0.0, 0.0]},
    {"name": "book", "shape": "box", "size": [0.2, 0.15, 0.05], "support": "table", "at": [-0.3, 0.1]},
]}


def _scene(**change) -> str:
    d = json.loads(json.dumps(GOOD))
    d.update(change)
    return json.dumps(d)


def _obj(**change) -> str:
    o = dict(GOOD["objects"][0], **change)
    return _scene(objects=[o, GOOD["objects"][1]])


def _room_cloud(rng) -> np.ndarray:
    """A small room: floor, two walls, a table top and a box on it (z up, metres)."""
    floor = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]
    walls = _walls(rng, 800)
    top = np.c_[rng.uniform(-0.6, 0.6, (1500, 2)), np.full(1500, 0.75)]
    box = np.c_[rng.uniform(-0.1, 0.1, (400, 2)), rng.uniform(0.75, 0.95, 400)]
    return np.vstack([floor, walls, top, box])


def _walls(rng, n: int) -> np.ndarray:
    """Two walls of a 4 m room, 2.5 m high: no floor, nothing on a support."""
    along, up = rng.uniform(-2, 2, n), rng.uniform(0, 2.5, n)
    return np.vstack([np.c_[np.full(n, -2.0), along, up], np.c_[along, np.full(n, 2.0), up]])


def _ply_binary(pts: np.ndarray, claimed: int) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {claimed}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    return head + pts.astype("<f4").tobytes()


def _ply_ascii(pts: np.ndarray, claimed: int) -> str:
    head = (f"ply\nformat ascii 1.0\nelement vertex {claimed}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n")
    return head + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in pts)


def _pcd(pts: np.ndarray, claimed: int) -> str:
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {claimed}\nHEIGHT 1\nPOINTS {claimed}\nDATA ascii\n")
    return head + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in pts)


def _png(a: np.ndarray) -> bytes:
    """A grey PNG of a uint8 or uint16 array, or an RGB one of [H,W,3] uint8 (no PIL needed)."""
    h, w = a.shape[:2]
    depth, colour = (16, 0) if a.dtype == np.uint16 else (8, 2 if a.ndim == 3 else 0)
    raw = a.astype(">u2" if depth == 16 else "u1").reshape(h, -1).tobytes()
    row = len(raw) // h
    data = b"".join(b"\x00" + raw[i * row:(i + 1) * row] for i in range(h))

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body))

    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(data)) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


INTR = {"fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0, "depth_scale": 1000.0}


def _rgbd(d: Path, depth: np.ndarray | None, intr: dict | str | None, color: np.ndarray | None = None):
    d.mkdir()
    if depth is not None:
        (d / "depth.png").write_bytes(_png(depth))
    if intr is not None:
        (d / "intrinsics.json").write_text(intr if isinstance(intr, str) else json.dumps(intr))
    if color is not None:
        (d / "color.png").write_bytes(_png(color))


def make(folder: str | Path) -> Path:
    f = Path(folder)
    f.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    room = _room_cloud(rng)
    w = {  # name -> text or bytes
        "good.json": json.dumps(GOOD),
        # scene JSON variants
        "empty.json": "",
        "syntax.json": '{"name": "room", "objects": [',
        "list.json": "[1, 2, 3]",
        "no_objects.json": json.dumps({"name": "room", "furniture": [TABLE]}),
        "bad_shape.json": _obj(shape="pyramid"),
        "neg_radius.json": _obj(radius=-0.04),
        "no_support.json": _obj(support="shelf"),
        "off_support.json": _obj(at=[5.0, 5.0]),  # room coordinates where the support's offset belongs
        "nan_height.json": _obj(height="NaN"),
        "dup_names.json": _scene(objects=[GOOD["objects"][0], GOOD["objects"][0]]),
        "zero_objects.json": _scene(objects=[]),
        # clouds
        "room.ply": _ply_binary(room, len(room)),  # a valid scan, refused only by a small input.max_points
        "truncated.ply": _ply_binary(room[:10], 1000)[:-5],
        "count_short.ply": _ply_ascii(room[:50], 100),
        "not_ply.ply": b"\x00\x01garbage",
        "truncated.pcd": _pcd(room[:0], 500),
        "no_xyz.pcd": ("VERSION 0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n"
                       "DATA ascii\n1 2 3\n"),
        # a word among the numbers: Open3D stops there and pads the cloud with stale memory (PLY) or reads
        # the word as 0 (PCD)
        "word.ply": _ply_ascii(room[:50], 50).replace("end_header\n", "end_header\n0.1 x 0.2\n", 1),
        "word.pcd": ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 2\n"
                     "DATA ascii\n1 2 3\n1 two 3\n"),
        "words.xyz": "1 2 3\nhello world again\n",
        "two_cols.xyz": "1 2\n3 4\n",
        "shape.npy": None,
        "plane.npy": np.c_[rng.uniform(-2, 2, (4000, 2)), np.zeros(4000)],
        "walls.npy": _walls(rng, 2000),
        "upside_down.npy": room * np.array([1.0, 1.0, -1.0]),
        "km.npy": room / 1000.0,
        "duplicated.npy": np.tile(room[:1], (5000, 1)),
        "single.npy": room[:1],
        "huge.npy": room * 1e9,
        "empty.ply": b"",
    }
    for name, v in w.items():
        p = f / name
        if name == "shape.npy":
            np.save(p, np.zeros((10, 4, 2)))
        elif isinstance(v, np.ndarray):
            np.save(p, v)
        elif isinstance(v, bytes):
            p.write_bytes(v)
        else:
            p.write_text(v)
    # RGB-D folders
    z16 = np.full((48, 64), 1500, np.uint16)
    _rgbd(f / "rgbd_8bit", np.full((48, 64), 150, np.uint8), INTR)
    _rgbd(f / "rgbd_no_intr", z16, None)
    _rgbd(f / "rgbd_bad_keys", z16, {"focal": 50.0, "center": [32, 24]})
    _rgbd(f / "rgbd_bad_intr_json", z16, "{fx: 50")
    _rgbd(f / "rgbd_size", z16, INTR, np.zeros((24, 32, 3), np.uint8))
    _rgbd(f / "rgbd_zero", np.zeros((48, 64), np.uint16), INTR)
    # --config TOML
    (f / "syntax.toml").write_text("[wind\nspeed_ms = 3\n")
    (f / "unknown_key.toml").write_text("[wind]\nspeed_mph = 30\n")
    (f / "unknown_section.toml").write_text("[weather]\nrain = 1\n")
    (f / "wrong_type.toml").write_text('[wind]\nspeed_ms = "fast"\n')
    # fit: rankings / choices / judgments and params.json
    (f / "fit").mkdir()
    (f / "fit" / "s0.json").write_text(_scene(name="s0"))
    (f / "fit" / "empty.csv").write_text("")
    (f / "fit" / "header_only.csv").write_text("scene,object,p_yes,n_raters\n")
    (f / "fit" / "unknown_scene.csv").write_text("scene,object,p_yes,n_raters\ns9,mug,0.8,10\n")
    (f / "fit" / "unknown_object.csv").write_text("scene,object,p_yes,n_raters\ns0,vase,0.8,10\n")
    (f / "fit" / "bad_columns.csv").write_text("where,what\ns0,mug\n")
    (f / "fit" / "one_object.csv").write_text("participant,scene,order\np1,s0,mug\n")
    (f / "fit" / "ties.csv").write_text("participant,scene,order\np1,s0,mug=book\n")
    (f / "fit" / "twice.csv").write_text("participant,scene,order\np1,s0,mug>mug\n")
    (f / "fit" / "pair_tie.csv").write_text("participant,scene,a,b,winner\np1,s0,mug,book,\n")
    (f / "fit" / "p_out.csv").write_text("scene,object,p_yes,n_raters\ns0,mug,1.7,10\n")
    (f / "params_syntax.json").write_text('{"mu": ')
    (f / "params_unknown.json").write_text(json.dumps({"params": {"gravity_on_mars": 3.7}}))
    (f / "params_bounds.json").write_text(json.dumps({"params": {"friction_scale": -5.0}}))
    (f / "params_list.json").write_text("[1, 2]")
    # validate --truth
    (f / "truth_no_fields.json").write_text(json.dumps({"scene": "room"}))
    (f / "truth_wind_only.json").write_text(json.dumps({"fields": {"wind": {"mug": 0.1}}}))
    (f / "truth_other_objects.json").write_text(
        json.dumps({"fields": {"wind_12": {"vase": {"p_fall": 0.1, "ci95": [0.05, 0.2]}}}}))
    # mocap
    (f / "empty.trc").write_text("")
    (f / "walk.mp4").write_bytes(b"\x00" * 64)
    (f / "no_markers.npz").write_bytes(b"")
    np.savez(f / "no_positions.npz", t=np.arange(10) / 100.0)
    np.savez(f / "no_rate.npz", positions=np.zeros((10, 3, 3)))
    (f / "no_markers.trc").write_text(
        "PathFileType\t4\t(X/Y/Z)\tw.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
        "100\t100\t3\t0\tmm\nFrame#\tTime\n\t\n1\t0.00\n2\t0.01\n3\t0.02\n")
    (f / "empty.bvh").write_text("")
    (f / "cut.bvh").write_text("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0")
    np.savez(f / "walk.npz", positions=np.zeros((10, 3, 3)), rate_hz=100.0)
    # physion
    (f / "physion_nocols").mkdir()
    (f / "physion_nocols" / "human_by_stim.csv").write_text("stim,answer\na,1\n")
    (f / "physion_nocols" / "geometry_objects.csv").write_text("stim,x\na,1\n")
    (f / "physion_nohuman").mkdir()
    (f / "physion_nohuman" / "geometry_objects.csv").write_text("stim_name,x\na,1\n")
    (f / "physion_empty").mkdir()
    (f / "physion_empty" / "human_by_stim.csv").write_text("stim_name,p_yes\n")
    (f / "physion_empty" / "geometry_objects.csv").write_text("stim_name,x\n")
    return f


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: make_corpus.py FOLDER")
    print(make(sys.argv[1]))

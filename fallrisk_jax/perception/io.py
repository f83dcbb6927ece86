"""Host-side input readers: point clouds, meshes, RGB-D frames and primitive scene JSON.

``load_input(path)`` auto-detects the format by extension and content and returns either a ``SceneSpec``
(primitive scene ``.json``) or a ``PointCloud`` (everything else). Points stay in the input's frame and units;
``PointCloud.frame_hint`` says what is known about the frame ("camera": x right, y down, z forward, as PCL/TUM
camera clouds; "z_up"; or "unknown") and ``PointCloud.viewpoints`` where the sensor(s) stood, when known.
Unit checks (millimetres, kilometres) happen in :func:`to_metres`, which ``perception.pipeline`` calls.

Every failure is an ``InputError`` with a one-line message naming the problem and the fix.
"""
from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.perception.layout import (
    PLY_BYTES,
    ascii_values,
    check_budget,
    check_count,
    header_text,
    pcd_layout,
)

log = logging.getLogger(__name__)

CLOUD_EXT = {".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".txt", ".npy", ".npz"}
MESH_EXT = {".obj", ".stl", ".glb", ".gltf", ".off"}
MESH_SAMPLES_PER_M2 = 40000  # ~5 mm spacing when a mesh is sampled to points
MESH_MAX_SAMPLES = 2_000_000
DEFAULT_MAX_POINTS = 40_000_000  # config input.max_points: ~8 GB to perceive at the ~200 B/point measured


@dataclass
class PointCloud:
    """Points ``[N, 3]`` (float64, the input's frame and units), colours ``[N, 3]`` in [0, 1] or None."""

    points: np.ndarray
    colors: np.ndarray | None = None
    source: str = ""
    kind: str = "cloud"  # cloud | mesh | rgbd | array
    units: str = "unknown"  # what the file says ("m", "mm") or "unknown" (perception checks the extent)
    scale: float = 1.0  # factor that turns these coordinates into metres (set by to_metres)
    frame_hint: str = "unknown"  # camera | z_up | unknown
    viewpoints: np.ndarray | None = None  # [V, 3] sensor positions in this frame, when known
    warnings: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.points)


def _warn(cloud: PointCloud, msg: str) -> None:
    cloud.warnings.append(msg)
    log.warning(msg)


def _finite(points: np.ndarray, colors: np.ndarray | None, src: str) -> tuple[np.ndarray, np.ndarray | None]:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(points).all(axis=1)
    if colors is not None:
        colors = np.asarray(colors)  # optional: colours that do not fit the points are dropped
        fits = np.issubdtype(colors.dtype, np.number) and colors.size == points.size
        colors = colors.astype(np.float64).reshape(-1, 3) if fits else None
    if len(points) == 0:
        raise InputError(f"{src}: the cloud is empty (0 points); give a scan with points")
    if not ok.any():
        raise InputError(f"{src}: all {len(points)} points are NaN/inf (no valid depth); give a scan with "
                         f"valid points")
    if not ok.all():
        points = points[ok]
        colors = None if colors is None else colors[ok]
    if colors is not None and not np.isfinite(colors).all():
        colors = None  # NaN/inf colours: the scan's colour is unknown
    if colors is not None:
        if colors.max() > 1.0 + 1e-6:
            colors = colors / 255.0
        colors = np.clip(colors, 0.0, 1.0)
    return points, colors


def _o3d_cloud(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(p), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pc.points)
    cols = np.asarray(pc.colors) if pc.has_colors() else None
    return pts, cols


def _read_pcd(p: Path, max_points: int | None = None) -> PointCloud:
    head = header_text(p)
    if not head.lstrip().startswith(("#", "VERSION", "FIELDS")) or "DATA" not in head:
        raise InputError(f"{p}: not a valid PCD file (header has no FIELDS/DATA lines); "
                         f"re-export it as PCD v0.7")
    fields = re.search(r"^FIELDS\s+(.*)$", head, re.M)
    if not fields or not {"x", "y", "z"} <= set(fields.group(1).split()):
        raise InputError(f"{p}: PCD header has no x y z fields; re-export with x, y, z")
    npts = re.search(r"^POINTS\s+(\d+)\s*$", head, re.M)
    if not npts:  # without it Open3D falls back on WIDTH x HEIGHT, or on no number at all
        raise InputError(f"{p}: PCD header has no POINTS count; re-export it as PCD v0.7")
    pcd_layout(p, head, int(npts.group(1)))
    check_budget(p, int(npts.group(1)), max_points)  # after the layout check: a cut file is corrupt, not big
    n = int(npts.group(1))
    data = re.search(r"^DATA\s+(\S+)[^\n]*\n?", head, re.M)
    if data and data.group(1).lower() == "ascii":  # Open3D reads a word as 0 and drops NaN/inf rows
        names = fields.group(1).split()
        cm = re.search(r"^COUNT\s+(.*)$", head, re.M)
        counts = [int(c) for c in cm.group(1).split()] if cm else [1] * len(names)
        offset = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        a = ascii_values(p, data.end(), n, int(offset[-1]), "PCD")
        pts = a[:, [offset[names.index(c)] for c in "xyz"]]
        packed = next((c for c in ("rgb", "rgba") if c in names), None)
        cols = None
        if packed:  # PCL packs 0x00RRGGBB into one value: a float's bits (TYPE F) or an unsigned int (U)
            tm = re.search(r"^TYPE\s+(.*)$", head, re.M)
            kind = (tm.group(1).split() + ["F"] * len(names))[names.index(packed)] if tm else "F"
            v = a[:, offset[names.index(packed)]]
            ok = np.isfinite(v)
            bits = np.zeros(n, np.uint32)
            bits[ok] = (v[ok].astype(np.float32).view(np.uint32) if kind.upper() == "F"
                        else v[ok].astype(np.uint64).astype(np.uint32))
            cols = np.stack([(bits >> 16) & 255, (bits >> 8) & 255, bits & 255], axis=1).astype(np.float64)
    else:
        pts, cols = _o3d_cloud(p)
    if n > 0 and len(pts) == 0:
        raise InputError(f"{p}: corrupt PCD (header says {n} points, none could be read); "
                         f"re-export the file")
    pts, cols = _finite(pts, cols, str(p))
    vp = re.search(r"^VIEWPOINT\s+(.*)$", head, re.M)
    height = re.search(r"^HEIGHT\s+(\d+)", head, re.M)
    try:  # the sensor position is optional: a VIEWPOINT that is not 3 finite numbers is ignored
        v = [float(x) for x in vp.group(1).split()[:3]] if vp else []
    except ValueError:
        v = []
    vpt = np.array([v]) if len(v) == 3 and np.isfinite(v).all() else None
    organized = bool(height and int(height.group(1)) > 1)
    # PCL clouds straight from a depth sensor are in camera coordinates (x right, y down, z forward)
    frame = "camera" if organized else "unknown"
    return PointCloud(pts, cols, str(p), "cloud", "unknown", 1.0, frame, vpt)


def _read_ply(p: Path, max_points: int | None = None) -> PointCloud:
    head = header_text(p)
    if not head.startswith("ply") or "end_header" not in head:
        raise InputError(f"{p}: not a valid PLY file (no 'ply ... end_header' header); re-export it")
    faces = re.search(r"^element\s+face\s+(\d+)", head, re.M)
    verts = re.search(r"^element\s+vertex\s+(\d+)\s*$", head, re.M)
    if faces and int(faces.group(1)) > 0:
        return _read_mesh(p)
    if not verts or int(verts.group(1)) == 0:
        raise InputError(f"{p}: the PLY file holds no vertices; give a scan with points")
    props = set(re.findall(r"^property\s+\S+\s+(\S+)\s*$", head, re.M))
    if not {"x", "y", "z"} <= props:
        raise InputError(f"{p}: PLY vertices have no x y z properties; re-export with x, y, z")
    fmt = re.search(r"^format\s+(\S+)", head, re.M)
    vprops = re.search(r"^element\s+vertex\s+\d+\s*\n((?:property\s.*\n)*)", head.replace("\r\n", "\n"), re.M)
    types = [(ln.split() + ["?"])[1] for ln in vprops.group(1).split("\n") if ln] if vprops else []
    if fmt and types and all(t in PLY_BYTES for t in types):  # no list property: fixed-size vertices
        end = re.search(r"end_header[^\n]*\n?", head)
        start = end.end() if end else len(head)
        nbytes = None if fmt.group(1) == "ascii" else sum(PLY_BYTES[t] for t in types)
        check_count(p, start, int(verts.group(1)), len(types), nbytes, "PLY")
    check_budget(p, int(verts.group(1)), max_points)  # after the count check: a cut file is corrupt, not big
    n = int(verts.group(1))
    if fmt and fmt.group(1) == "ascii" and types and all(t in PLY_BYTES for t in types):
        names = [ln.split()[2] for ln in vprops.group(1).split("\n") if ln]
        end = re.search(r"end_header[^\n]*\n?", head)
        a = ascii_values(p, end.end() if end else len(head), n, len(names), "PLY")
        col = {nm: i for i, nm in enumerate(names)}
        rgb = [col.get(c) for c in ("red", "green", "blue")]
        pts, cols = a[:, [col["x"], col["y"], col["z"]]], (a[:, rgb] if None not in rgb else None)
    else:
        pts, cols = _o3d_cloud(p)
    if len(pts) != n:  # Open3D stops at a value it cannot parse and returns what it has (or stale memory)
        raise InputError(f"{p}: corrupt PLY (header says {n} vertices, {len(pts)} could be read); "
                         f"re-export the file")
    pts, cols = _finite(pts, cols, str(p))
    comments = " ".join(re.findall(r"^comment\s+(.*)$", head, re.M)).lower()
    frame = "z_up" if "z up" in comments else "unknown"
    units = "m" if "metre" in comments or "meter" in comments else "unknown"
    cloud = PointCloud(pts, cols, str(p), "cloud", units, 1.0, frame, None)
    views = p.with_name(p.stem + "_views.json")  # the dev scans' sensor poses, when shipped beside the cloud
    if views.exists():
        try:
            eyes = [v["eye"] for v in json.loads(views.read_text()).get("views", [])]
            if eyes:
                cloud.viewpoints = np.asarray(eyes, dtype=float).reshape(-1, 3)
        except (ValueError, KeyError, TypeError):
            pass
    return cloud


def _read_text(p: Path, max_points: int | None = None) -> PointCloud:
    if max_points is not None:  # parsed rows cost ~100 B a number: count the lines first, in blocks
        with open(p, "rb") as fh:
            n = sum(b.count(b"\n") for b in iter(lambda: fh.read(1 << 24), b""))
        check_budget(p, n, max_points)
    rows = []
    try:
        with open(p, errors="replace") as fh:
            for line in fh:
                parts = line.replace(",", " ").split()
                if not parts or parts[0].startswith("#"):
                    continue
                try:
                    vals = [float(x) for x in parts]
                except ValueError:
                    raise InputError(f"{p}: line {line.strip()[:40]!r} is not numbers; give 'x y z [r g b]' "
                                     f"rows") from None
                if len(vals) == 1 and not rows:  # .pts files start with a point count
                    continue
                rows.append(vals)
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text point file; give 'x y z [r g b]' rows") from None
    if not rows:
        raise InputError(f"{p}: the cloud is empty (0 points); give a scan with points")
    width = min(len(r) for r in rows)
    if width < 3:
        raise InputError(f"{p}: rows have fewer than 3 numbers; give 'x y z [r g b]' rows")
    a = np.array([r[:width] for r in rows], dtype=np.float64)
    pts = a[:, :3]
    cols = None
    if width >= 6:
        c = a[:, width - 3:width] if width in (6, 9) or p.suffix.lower() != ".pts" else a[:, 4:7]
        if width == 7 and p.suffix.lower() == ".pts":  # x y z intensity r g b
            c = a[:, 4:7]
        if np.nanmin(c) >= 0 and np.nanmax(c) <= 255:
            cols = c
    pts, cols = _finite(pts, cols, str(p))
    return PointCloud(pts, cols, str(p), "cloud")


def _npy_points(p: Path, a) -> int:
    """Points in an .npy (memory-mapped, nothing read) or in an .npz member's header."""
    if isinstance(a, np.ndarray):
        shape = a.shape
    else:
        keys = list(a.keys())
        key = "points" if "points" in keys else (keys[0] if keys else None)
        if key is None:
            return 0
        try:
            with a.zip.open(key + ".npy") as fh:
                version = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                    np.lib.format.read_array_header_2_0
                shape = read(fh)[0]
        except Exception:  # a damaged member: the full read below reports it
            return 0
    return int(np.prod(shape[:-1])) if len(shape) >= 2 else 0


def _read_npy(p: Path, max_points: int | None = None) -> PointCloud:
    try:
        if max_points is not None:
            check_budget(p, _npy_points(p, np.load(p, allow_pickle=False, mmap_mode="r")), max_points)
        a = np.load(p, allow_pickle=False)
    except InputError:
        raise
    except Exception as e:  # numpy raises many types for a broken header (ValueError, TokenError, EOFError)
        why = " ".join(f"{type(e).__name__}: {e}".split())[:100]
        raise InputError(f"{p}: not a readable .npy/.npz array ({why}); save with numpy.save") from None
    if isinstance(a, np.lib.npyio.NpzFile):
        keys = list(a.keys())
        key = "points" if "points" in keys else (keys[0] if keys else None)
        if key is None:
            raise InputError(f"{p}: the .npz holds no arrays; save 'points' [N,3]")
        try:  # members are read lazily: a damaged zip shows here (BadZipFile, OSError, zlib.error, ...)
            cols = a["colors"] if "colors" in keys else None
            a = a[key]
        except Exception as e:
            why = " ".join(f"{type(e).__name__}: {e}".split())[:100]
            raise InputError(f"{p}: not a readable .npz archive ({why}); save with numpy.savez") from None
    else:
        cols = None
    a = np.asarray(a)
    if a.ndim < 2 or a.shape[-1] not in (3, 6):
        raise InputError(f"{p}: array shape {a.shape} is not [N,3] or [N,6] (x y z [r g b]); reshape it")
    if not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{p}: array of {a.dtype} is not numbers; save float x y z [r g b] values")
    frame = "camera" if a.ndim == 3 else "unknown"  # an organized [H, W, 3] array comes from a depth camera
    a = a.reshape(-1, a.shape[-1]).astype(np.float64)
    if a.shape[1] == 6:
        cols = a[:, 3:]
    pts, cols = _finite(a[:, :3], cols, str(p))
    return PointCloud(pts, cols, str(p), "array", frame_hint=frame)


def _read_mesh(p: Path) -> PointCloud:
    import trimesh

    try:
        m = trimesh.load(str(p), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for broken files
        raise InputError(f"{p}: cannot read the mesh ({type(e).__name__}: {str(e)[:80]}); "
                         f"re-export it") from None
    faces = getattr(m, "faces", None)
    if faces is None or len(faces) == 0:
        raise InputError(f"{p}: the mesh has no faces; export it with faces, or as a point cloud (PLY/PCD)")
    faces, verts = np.asarray(faces), np.asarray(getattr(m, "vertices", np.zeros((0, 3))))
    if verts.ndim != 2 or verts.shape[1] != 3:  # trimesh keeps what the file says when process=False
        raise InputError(f"{p}: corrupt mesh (vertices of shape {verts.shape}, not [N, 3]); re-export it")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise InputError(f"{p}: corrupt mesh (a face refers to vertex {faces.max()}, the file has "
                         f"{len(verts)}; or a negative index); re-export it")
    area = float(m.area)
    if not np.isfinite(area) or area <= 0:
        raise InputError(f"{p}: the mesh has zero surface area; export a mesh with real faces")
    n = int(np.clip(area * MESH_SAMPLES_PER_M2, 20000, MESH_MAX_SAMPLES))
    rng = np.random.default_rng(0)
    pts, fidx = trimesh.sample.sample_surface(m, n, seed=rng)
    cols = None
    try:
        vis = m.visual
        if vis.kind == "vertex":
            vc = np.asarray(vis.vertex_colors)[:, :3] / 255.0
            cols = vc[m.faces[fidx]].mean(axis=1)
        elif vis.kind == "face":
            cols = np.asarray(vis.face_colors)[fidx, :3] / 255.0
        elif vis.kind == "texture":
            cv = vis.to_color().vertex_colors
            cols = np.asarray(cv)[:, :3][m.faces[fidx]].mean(axis=1) / 255.0
    except Exception:  # colour is optional; geometry is what matters
        cols = None
    pts, cols = _finite(pts, cols, str(p))
    frame = "y_up" if p.suffix.lower() in (".glb", ".gltf") else "unknown"  # glTF is y up by definition
    return PointCloud(pts, cols, str(p), "mesh", frame_hint=frame)


def _read_rgbd(d: Path, max_points: int | None = None) -> PointCloud:
    from PIL import Image

    depth_p, intr_p = d / "depth.png", d / "intrinsics.json"
    if not depth_p.exists() or not intr_p.exists():
        lacks = " and ".join(q.name for q in (depth_p, intr_p) if not q.exists())
        raise InputError(f"{d}: no {lacks}; an RGB-D folder needs depth.png and intrinsics.json "
                         f'({{"fx", "fy", "cx", "cy", "depth_scale"}}; color.png optional)')
    try:
        intr = json.loads(intr_p.read_text())
        fx, fy, cx, cy = (float(intr[k]) for k in ("fx", "fy", "cx", "cy"))
        scale = float(intr.get("depth_scale", 1000.0))
    except (ValueError, KeyError, TypeError, OverflowError, RecursionError):
        raise InputError(f"{intr_p}: needs numbers fx, fy, cx, cy (and depth_scale); fix the file") from None
    try:
        with Image.open(depth_p) as im:  # lazy: the size comes from the header
            w, h = im.size
    except Exception:
        raise InputError(f"{depth_p}: cannot read the depth image; give a 16-bit PNG") from None
    check_budget(depth_p, w * h, max_points)
    try:
        depth = np.asarray(Image.open(depth_p)).astype(np.float64)
    except Exception:
        raise InputError(f"{depth_p}: cannot read the depth image; give a 16-bit PNG") from None
    if depth.ndim != 2:
        raise InputError(f"{depth_p}: depth must be a single-channel image, got shape {depth.shape}")
    if Image.open(depth_p).mode in ("1", "L", "P"):
        raise InputError(f"{depth_p} is 8-bit; a depth image must be 16-bit (millimetres, or depth_scale in "
                         f"intrinsics.json)")
    z = depth / scale
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    ok = (z > 0) & np.isfinite(z)
    pts = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)[ok]
    cols = None
    cp = d / "color.png"
    if cp.exists():
        try:
            c = np.asarray(Image.open(cp).convert("RGB"))
        except Exception:
            c = None  # colour is optional: an unreadable color.png leaves the scan uncoloured
        if c is not None and c.shape[:2] != z.shape:
            raise InputError(f"{cp}: color.png is {c.shape[1]}x{c.shape[0]} but depth.png is {w}x{h}; give "
                             f"frames of the same size (colour registered to depth), or remove color.png")
        cols = None if c is None else c[ok] / 255.0
    if not ok.any():
        raise InputError(f"{depth_p}: no valid depth (all zero); give a frame with depth")
    pts, cols = _finite(pts, cols, str(d))
    return PointCloud(pts, cols, str(d), "rgbd", "m", 1.0, "camera", np.zeros((1, 3)))


def load_input(path: str | Path, max_points: int | None = DEFAULT_MAX_POINTS, **scene_kw):
    """Read any supported input. Returns ``SceneSpec`` for primitive ``.json`` (``scene_kw`` go to
    ``spec.load_scene_json``, e.g. the material defaults), else ``PointCloud``. A cloud of more than
    ``max_points`` points (config ``input.max_points``; None: no limit) is refused before its data is read."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder; check the path")
    if p.is_dir():
        return _read_rgbd(p, max_points)
    ext = p.suffix.lower()
    if p.stat().st_size == 0:
        what = "a scene with furniture and objects" if ext == ".json" else "a scan with points"
        raise InputError(f"{p}: the file is empty (0 bytes); give {what}")
    if ext == ".json":
        from fallrisk_jax.scene.spec import load_scene_json

        return load_scene_json(p, **scene_kw)
    if ext == ".pcd":
        return _read_pcd(p, max_points)
    if ext == ".ply":
        return _read_ply(p, max_points)
    if ext in (".npy", ".npz"):
        return _read_npy(p, max_points)
    if ext in MESH_EXT:
        return _read_mesh(p)
    if ext in (".xyz", ".xyzn", ".xyzrgb", ".pts", ".txt", ".csv", ".asc"):
        return _read_text(p, max_points)
    # unknown extension: sniff the content
    head = header_text(p, 512)
    if head.startswith("ply"):
        return _read_ply(p, max_points)
    if "FIELDS" in head and "DATA" in head:
        return _read_pcd(p, max_points)
    raise InputError(f"{p}: unknown input type {ext!r}; give PLY, PCD, XYZ/PTS, NPY, OBJ/STL/GLB, "
                     f"a scene .json or an RGB-D folder (depth.png + intrinsics.json)")


def to_metres(cloud: PointCloud) -> PointCloud:
    """Check the cloud's units from its extent; rescale millimetres (with a warning), refuse implausible
    units.

    A room scan spans 0.2-60 m. A robust extent (1st-99th percentile) above 100 units is taken as millimetres
    (or centimetres if that alone gives a room-sized extent); below 0.02 units the cloud is refused
    (kilometres or a wrong scale), as it is when the extent is above 2e5 units.
    """
    pts = cloud.points
    if len(pts) > 200000:
        sample = pts[np.random.default_rng(0).choice(len(pts), 200000, replace=False)]
    else:
        sample = pts
    lo, hi = np.percentile(sample, [1, 99], axis=0)
    ext = float(np.max(hi - lo))
    src = cloud.source or "the cloud"
    if len(pts) == 1 or not np.ptp(pts, axis=0).any():
        what = "1 point" if len(pts) == 1 else f"{len(pts)} points, all the same point"
        raise InputError(f"{src}: the cloud is {what}; give a scan of the room (floor, furniture, objects)")
    if cloud.units == "m" or (0.02 <= ext <= 100.0):
        cloud.scale = 1.0
        return cloud
    if ext > 100.0 and ext <= 2e5:
        cloud.scale = 0.001
        cloud.units = "mm"
        _warn(cloud, f"{src}: extent {ext:.0f} units is too large for metres; assuming millimetres "
                     f"(scaled by 0.001). Convert the file to metres to silence this")
        return cloud
    if ext > 2e5:
        raise InputError(f"{src}: extent {ext:.3g} units is implausible for a room in m or mm; "
                         f"convert the scan to metres")
    raise InputError(f"{src}: extent {ext:.3g} units is too small for a room scan in metres (kilometres?); "
                     f"convert the scan to metres")

"""Pictures of a scored scan for people: a risk-coloured cloud (PLY/GLB) and a top + side PNG.

``risks`` maps object name (``SceneSpec.objects[i].name``, also ``Segmentation.names[i]``) to its risk in
joules (risk_J), coloured on viz's fixed log scale (1 mJ green .. 100 J red, under 1 mJ pale green);
objects missing from it are drawn blue. Host only (numpy, matplotlib, trimesh).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import atomic_path, write_bytes_atomic, write_savefig_atomic
from fallrisk_jax.report.viz import (
    DPI,
    RISK_VMIN_J,
    crop_limits,
    fmt_j,
    place_labels,
    risk_colorbar,
    risk_rgb,
)

GREY = np.array([0.62, 0.62, 0.62])
FLOOR_C = np.array([0.80, 0.80, 0.78])
UNSCORED = np.array([0.3, 0.45, 0.9])
N_LABELS = 8
INVALID = -3  # perception.segment.INVALID_LABEL: a NaN point of the input


def point_colors(cloud, seg, risks: dict) -> np.ndarray:
    """[N, 3] colours: objects by risk, the rest the scan's colour (dimmed) or grey."""
    n = len(seg.labels)
    base = np.asarray(cloud.colors, float) if getattr(cloud, "colors", None) is not None and \
        len(cloud.colors) == n else np.tile(GREY, (n, 1))
    col = 0.35 + 0.45 * base
    col[seg.labels == -2] = 0.5 * col[seg.labels == -2] + 0.5 * FLOOR_C
    for k, name in enumerate(seg.names):
        m = seg.labels == k
        if not m.any():
            continue
        col[m] = risk_rgb([risks[name]])[0] if name in risks else UNSCORED
    return col


def write_risk_cloud(path, cloud, seg, risks: dict) -> Path:
    """Write the scan (input frame) with objects coloured by risk; ``.ply`` or ``.glb`` by extension."""
    import trimesh

    path = Path(path)
    pts = np.asarray(cloud.points, float)
    if len(pts) != len(seg.labels):
        raise InputError(f"{path}: cloud ({len(pts)} points) and segmentation ({len(seg.labels)}) differ; "
                         f"pass the cloud given to perceive()")
    ok = np.isfinite(pts).all(axis=1)
    col = (point_colors(cloud, seg, risks)[ok] * 255).astype(np.uint8)
    rgba = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], axis=1)
    pc = trimesh.PointCloud(pts[ok], colors=rgba)
    ext = path.suffix.lower()
    if ext not in (".ply", ".glb"):
        raise InputError(f"{path}: write a .ply or .glb risk cloud")
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".ply":
        write_bytes_atomic(path, pc.export(file_type="ply"))
    else:
        with atomic_path(path) as tmp:
            trimesh.Scene([pc]).export(str(tmp), file_type="glb")
    return path


def label_cloud_bytes(cloud, seg) -> bytes:
    """Binary little-endian PLY of the scan's valid points (input frame, double x y z), its colours when
    it has them (uchar red green blue) and an int ``label`` per point: the object's index ``k`` (risk.json's
    ``objects[k]``; a ``comment label k <id>`` header line names each), -1 furniture or other, -2 floor. The
    PCL / CloudCompare convention for a segmented cloud (a ``label`` scalar field)."""
    pts = np.asarray(cloud.points, float)
    if len(pts) != len(seg.labels):
        raise InputError(f"cloud ({len(pts)} points) and segmentation ({len(seg.labels)}) differ; pass the "
                         f"cloud given to perceive()")
    ok = np.isfinite(pts).all(axis=1) & (np.asarray(seg.labels) > INVALID)
    cols = getattr(cloud, "colors", None)
    has_col = cols is not None and len(cols) == len(pts)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if has_col:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    fields.append(("label", "<i4"))
    a = np.empty(int(ok.sum()), np.dtype(fields))
    a["x"], a["y"], a["z"] = pts[ok].T
    if has_col:
        c = np.clip(np.round(np.asarray(cols, float)[ok] * 255), 0, 255).astype(np.uint8)
        a["red"], a["green"], a["blue"] = c.T
    a["label"] = np.asarray(seg.labels)[ok]
    names = "".join(f"comment label {k} {' '.join(str(n).split())}\n" for k, n in enumerate(seg.names))
    props = "".join(f"property {'double' if t == '<f8' else 'uchar' if t == 'u1' else 'int'} {n}\n"
                    for n, t in fields)
    head = (f"ply\nformat binary_little_endian 1.0\ncomment fallrisk_jax segmentation: label -2 floor, -1 "
            f"furniture or other, k >= 0 object k\n{names}element vertex {len(a)}\n{props}end_header\n")
    return head.encode("ascii", "replace") + a.tobytes()


def write_label_cloud(path, cloud, seg) -> Path:
    """Write ``label_cloud_bytes`` to ``path`` (a ``.ply``), atomically."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise InputError(f"{path}: write the labelled cloud as a .ply")
    data = label_cloud_bytes(cloud, seg)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomic(path, data)


def _scan_title(spec, risks: dict, field: str | None, n_flagged: int | None, n_labelled: int) -> str:
    what = f"{field} risk" if field else "risk"
    vals = list(risks.values())
    vmax = max(vals, default=0.0)
    head = f"{spec.name}: {len(spec.objects)} objects, {len(spec.surfaces) - 1} supports; colour: {what} (J)"
    if (n_flagged == 0) if n_flagged is not None else vmax < RISK_VMIN_J:
        return f"{head}; nothing at risk (max {fmt_j(vmax)})"
    tail = f"{n_flagged} flagged, " if n_flagged else ""
    return f"{head}; {tail}max {fmt_j(vmax)}; the {n_labelled} riskiest labelled"


def plot_scan_risk(path, cloud, seg, spec, risks: dict, max_points: int = 60000, field: str | None = None,
                   n_flagged: int | None = None) -> Path:
    """PNG: the scan from above and from the side (engine frame), cropped to the objects and supports,
    objects' points coloured by risk (J, log scale, colour bar), supports outlined, the riskiest labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    pe = np.asarray(seg.engine_points, float) if seg.engine_points is not None else None
    if pe is None:
        raise InputError("the segmentation has no engine-frame points; pass the one perceive() returned")
    col = point_colors(cloud, seg, risks)
    ok = np.isfinite(pe).all(axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) > max_points:
        obj = idx[seg.labels[idx] >= 0]
        oth = idx[seg.labels[idx] < 0]
        keep = max(1, max_points - len(obj))
        oth = oth[np.random.default_rng(0).choice(len(oth), min(keep, len(oth)), replace=False)]
        idx = np.concatenate([oth, obj])
    sups = [s for s in spec.surfaces if not s.unbounded]
    objp = pe[idx[seg.labels[idx] >= 0]]
    focus = np.vstack([objp] + [np.c_[s.polygon, np.full(len(s.polygon), s.z)] for s in sups]
                      + [np.array([o.com for o in spec.objects]).reshape(-1, 3)])
    fig, axes = plt.subplots(1, 2, figsize=(15, 6.5), dpi=DPI)
    ranked = sorted((o for o in spec.objects if o.name in risks), key=lambda o: -risks[o.name])
    top = [o for o in ranked[:N_LABELS] if risks[o.name] >= RISK_VMIN_J]
    for ax, (a, b, title) in zip(axes, ((0, 1, "from above (x, y)"), (0, 2, "from the side (x, z)")),
                                 strict=True):
        order = np.argsort(pe[idx, 1] if b == 2 else pe[idx, 2])  # draw far / low points first
        ii = idx[order]
        ax.scatter(pe[ii, a], pe[ii, b], c=col[ii], s=0.6, linewidths=0, rasterized=True)
        if b == 1:
            for s in sups:
                poly = np.vstack([s.polygon, s.polygon[:1]])
                ax.plot(poly[:, 0], poly[:, 1], "-", lw=0.8, color="k" if not s.on_object else "m")
        xlim, ylim = crop_limits(focus[:, [a, b]], pad_frac=0.06, min_pad=0.08)
        ax.set_xlim(*xlim)
        ax.set_ylim(min(ylim[0], -0.05) if b == 2 else ylim[0], ylim[1])
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)" if b == 1 else "height above floor (m)")
    risk_colorbar(fig, axes[1])
    fig.suptitle(_scan_title(spec, risks, field, n_flagged, len(top)), fontsize=10)
    fig.tight_layout()
    boards = [s for s in sups if not s.on_object]
    for ax, b in zip(axes, (1, 2), strict=True):
        xy = [[o.com[0], o.com[b]] for o in top]
        texts = [f"{o.name.replace('object_', '#')} {fmt_j(risks[o.name])}" for o in top]
        colors = ["k"] * len(top)
        if b == 1:  # the supports' names and heights, after the objects' labels
            xy += [s.polygon.mean(axis=0).tolist() for s in boards]
            texts += [f"{s.id} ({s.z:.2f} m)" for s in boards]
            colors += ["0.4"] * len(boards)
        place_labels(ax, np.array(xy).reshape(-1, 2), texts, colors=colors, fontsize=6.5,
                     avoid=np.array([[o.com[0], o.com[b]] for o in spec.objects]))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_savefig_atomic(fig, path, dpi=DPI)
    plt.close(fig)
    return path

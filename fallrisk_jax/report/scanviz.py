"""Pictures of a scored scan for people: a risk-coloured cloud (PLY/GLB) and a top + side PNG.

``risks`` maps object name (``SceneSpec.objects[i].name``, also ``Segmentation.names[i]``) to a risk value in
[0, 1] (e.g. p_fall); objects missing from it are drawn grey. Host only (numpy, matplotlib, trimesh).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fallrisk_jax.errors import InputError

GREY = np.array([0.62, 0.62, 0.62])
FLOOR_C = np.array([0.80, 0.80, 0.78])


def _risk_rgb(v: np.ndarray) -> np.ndarray:
    """Green (0) -> yellow (0.5) -> red (1)."""
    v = np.clip(np.asarray(v, float), 0.0, 1.0)[:, None]
    g, y, r = np.array([0.1, 0.7, 0.2]), np.array([0.95, 0.85, 0.1]), np.array([0.9, 0.1, 0.1])
    return np.where(v < 0.5, g + (y - g) * (v / 0.5), y + (r - y) * ((v - 0.5) / 0.5))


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
        col[m] = _risk_rgb(np.array([risks[name]]))[0] if name in risks else np.array([0.3, 0.45, 0.9])
    return col


def write_risk_cloud(path, cloud, seg, risks: dict) -> Path:
    """Write the scan (input frame) with objects coloured by risk; ``.ply`` or ``.glb`` by extension."""
    import trimesh

    path = Path(path)
    pts = np.asarray(cloud.points, float)
    if len(pts) != len(seg.labels):
        raise InputError(f"{path}: cloud ({len(pts)} points) and segmentation ({len(seg.labels)}) differ; pass "
                         f"the cloud given to perceive()")
    ok = np.isfinite(pts).all(axis=1)
    col = (point_colors(cloud, seg, risks)[ok] * 255).astype(np.uint8)
    rgba = np.concatenate([col, np.full((len(col), 1), 255, np.uint8)], axis=1)
    pc = trimesh.PointCloud(pts[ok], colors=rgba)
    ext = path.suffix.lower()
    if ext not in (".ply", ".glb"):
        raise InputError(f"{path}: write a .ply or .glb risk cloud")
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".ply":
        path.write_bytes(pc.export(file_type="ply"))
    else:
        trimesh.Scene([pc]).export(str(path), file_type="glb")
    return path


def plot_scan_risk(path, cloud, seg, spec, risks: dict, max_points: int = 60000) -> Path:
    """PNG: the scan from above and from the side (engine frame), supports outlined, objects tagged with risk."""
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
    fig, axes = plt.subplots(1, 2, figsize=(15, 7))
    for ax, (a, b, title) in zip(axes, ((0, 1, "from above (x, y)"), (0, 2, "from the side (x, z)"))):
        order = np.argsort(pe[idx, 3 - a - b] if b == 2 else pe[idx, 2])  # draw far/low first
        ii = idx[order]
        ax.scatter(pe[ii, a], pe[ii, b], c=col[ii], s=0.6, linewidths=0)
        if b == 1:
            for s in spec.surfaces:
                if s.unbounded:
                    continue
                poly = np.vstack([s.polygon, s.polygon[:1]])
                ax.plot(poly[:, 0], poly[:, 1], "-", lw=0.8, color="k" if not s.on_object else "m")
                ax.text(s.polygon[:, 0].mean(), s.polygon[:, 1].mean(), f"{s.id}\n{s.z:.2f} m", fontsize=6,
                        color="k", ha="center")
        for o in spec.objects:
            v = risks.get(o.name)
            tag = o.name.replace("object_", "#") + ("" if v is None else f" {v:.2f}")
            x, y = o.com[a], o.com[b]
            ax.text(x, y, tag, fontsize=6, color="k", ha="center", va="bottom",
                    bbox=dict(boxstyle="round,pad=0.1", fc="white", alpha=0.6, lw=0))
        foc = idx[seg.labels[idx] != -2] if (seg.labels[idx] != -2).any() else idx
        lo, hi = np.percentile(pe[foc][:, [a, b]], [1, 99], axis=0)
        pad = 0.15 * (hi - lo) + 0.1
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(min(lo[1] - pad[1], -0.05) if b == 2 else lo[1] - pad[1], hi[1] + pad[1])
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)" if b == 1 else "height above floor (m)")
    fig.suptitle(f"{spec.name}: {len(spec.objects)} objects, {len(spec.surfaces) - 1} supports "
                 f"(colour: risk, green 0 -> red 1; blue = not scored)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path

"""Host-side figures: a top view of the scene, objects coloured by risk and tagged (like the seed's Fig. 10).

Colours mean the same in every figure, scene and field: risk in joules on a fixed log scale (``RISK_NORM``,
1 mJ to 100 J, green -> yellow -> red; below 1 mJ pale green, above 100 J dark red), with a colour bar in J.
Only the riskiest objects are labelled, and labels are pushed apart (``place_labels``) with leader lines.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, LogNorm, Normalize  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from fallrisk_jax.report.atomic import write_savefig_atomic
from fallrisk_jax.scene.spec import SceneSpec, circle_polygon, rect_polygon  # noqa: E402

RISK_VMIN_J, RISK_VMAX_J = 1e-3, 1e2
RISK_NORM = LogNorm(RISK_VMIN_J, RISK_VMAX_J)
RISK_CMAP = LinearSegmentedColormap.from_list(
    "risk", [(0.10, 0.70, 0.20), (0.95, 0.85, 0.10), (0.90, 0.10, 0.10)]
).with_extremes(under=(0.72, 0.86, 0.74), over=(0.45, 0.0, 0.0))  # under: pale green, scored but below 1 mJ
P_NORM = Normalize(0.0, 1.0)
N_LABELS = 6
DPI = 110
LABEL_BOX = dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", lw=0.4, alpha=0.9)


def risk_rgb(values_j) -> np.ndarray:
    """[N, 3] colours of risks in joules on the fixed log scale (0 and all under 1 mJ: the 'under' green)."""
    v = np.asarray(values_j, float).reshape(-1)
    return np.asarray(RISK_CMAP(RISK_NORM(np.where(v > 0, v, RISK_VMIN_J * 1e-3))))[:, :3]


def risk_colorbar(fig, ax, key: str = "risk_J"):
    """A colour bar in J (log) for risk_J, or in [0, 1] for p_fall."""
    norm = RISK_NORM if key == "risk_J" else P_NORM
    sm = plt.cm.ScalarMappable(cmap=RISK_CMAP, norm=norm)
    cb = fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.02, shrink=0.9,
                      extend="both" if key == "risk_J" else "neither")
    cb.set_label("risk (J)" if key == "risk_J" else key, fontsize=8)
    return cb


def fmt_j(v: float) -> str:
    return f"{v:.0f} J" if v >= 10 else f"{v:.2g} J" if v >= 0.01 else f"{1e3 * v:.2g} mJ"


def crop_limits(xy: np.ndarray, pad_frac: float = 0.08, min_pad: float = 0.1) -> tuple[tuple, tuple]:
    """Axis limits around the points ``xy`` [N, 2] with a margin (at least ``min_pad``)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if not len(xy):
        return (-1.0, 1.0), (-1.0, 1.0)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    pad = np.maximum(pad_frac * (hi - lo).max(), min_pad)
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _overlap(box, boxes) -> np.ndarray:
    """Overlap areas of ``box`` (x0, y0, x1, y1) with each row of ``boxes`` [n, 4]."""
    if not len(boxes):
        return np.zeros(0)
    w = np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0])
    h = np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1])
    return np.clip(w, 0, None) * np.clip(h, 0, None)


def _place(A, W, H, avoid, frame, dist_px: float) -> np.ndarray:
    """Greedy label placement in display px. For each label in turn (anchor ``A[i]``, size ``W[i]`` by
    ``H[i]``): the nearest spot on rings around its anchor (16 directions, away from the anchors' centre
    first) that stays inside ``frame``, overlaps no placed label and covers no point of ``avoid`` [m, 2];
    failing that, the spot with the least overlap. Returns label centres [n, 2]."""
    c = A.mean(axis=0)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    placed = np.zeros((0, 4))
    out = np.zeros_like(A)
    for i, a in enumerate(A):
        away = np.arctan2(*(a - c)[::-1]) if np.linalg.norm(a - c) > 1 else np.pi / 4
        order = ang[np.argsort(np.abs(np.angle(np.exp(1j * (ang - away)))), kind="stable")]
        best, best_cost = None, np.inf
        for k, r in enumerate((1.0, 1.8, 2.8, 4.0, 5.5, 7.5)):
            for th in order:
                ctr = a + (r * dist_px + 0.5 * np.hypot(W[i], H[i])) * np.array([np.cos(th), np.sin(th)])
                box = np.array([ctr[0] - W[i] / 2, ctr[1] - H[i] / 2, ctr[0] + W[i] / 2, ctr[1] + H[i] / 2])
                if box[0] < frame[0] or box[1] < frame[1] or box[2] > frame[2] or box[3] > frame[3]:
                    continue
                inside = ((avoid[:, 0] > box[0]) & (avoid[:, 0] < box[2]) & (avoid[:, 1] > box[1])
                          & (avoid[:, 1] < box[3])).sum()
                cost = _overlap(box, placed).sum() + 50.0 * inside + 1e-3 * k
                if cost < best_cost:
                    best, best_cost = ctr, cost
                if cost < 1e-2:
                    break
            if best_cost < 1e-2:
                break
        out[i] = best if best is not None else a
        w2, h2 = W[i] / 2, H[i] / 2
        placed = np.vstack([placed, [out[i, 0] - w2, out[i, 1] - h2, out[i, 0] + w2, out[i, 1] + h2]])
    return out


def place_labels(ax, xy, texts, avoid=None, fontsize: float = 7, colors=None, dist_px: float = 14.0) -> list:
    """Annotate points ``xy`` [n, 2] (data) with ``texts`` (in priority order), boxes kept apart and off the
    anchors and ``avoid`` points, leader lines to the points. Call once the layout is final (tight_layout)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if not len(xy):
        return []
    fig = ax.figure
    fig.canvas.draw()
    rend = fig.canvas.get_renderer()
    sizes = []
    for t in texts:
        probe = ax.text(0, 0, t, fontsize=fontsize, bbox=LABEL_BOX)
        bb = probe.get_window_extent(rend)
        sizes.append((bb.width + 4, bb.height + 4))
        probe.remove()
    W, H = np.array(sizes).T
    A = ax.transData.transform(xy)
    pts = A
    if avoid is not None:
        pts = np.vstack([A, ax.transData.transform(np.asarray(avoid, float).reshape(-1, 2))])
    bb = ax.get_window_extent(rend)
    P = _place(A, W, H, pts, (bb.x0 + 2, bb.y0 + 2, bb.x1 - 2, bb.y1 - 2), dist_px)
    pd = ax.transData.inverted().transform(P)
    out = []
    for k, t in enumerate(texts):
        col = "k" if colors is None else colors[k]
        out.append(ax.annotate(t, xy[k], xytext=pd[k], textcoords="data", fontsize=fontsize, color=col,
                               ha="center", va="center", bbox=LABEL_BOX, zorder=6, annotation_clip=False,
                               arrowprops=dict(arrowstyle="-", lw=0.6, color="0.35", shrinkA=0, shrinkB=1)))
    return out


def _footprint(o) -> np.ndarray:
    if o.shape == "box":
        return rect_polygon(o.center[0], o.center[1], o.size[0], o.size[1], o.yaw)
    return circle_polygon(o.center[0], o.center[1], o.size[0] / 2)  # a cylinder's or a sphere's disc


def panel_title(field: str, vals, flagged, thr, key: str = "risk_J") -> str:
    """``field: N flagged, max ...`` or ``field: nothing at risk (...)``."""
    vmax = float(np.max(vals)) if len(vals) else 0.0
    top = fmt_j(vmax) if key == "risk_J" else f"{vmax:.2f}"
    nf = int(np.sum(flagged))
    if nf == 0:
        return f"{field}: nothing at risk (all p_fall < {thr:g}; max {top})"
    return f"{field}: {nf} flagged (p_fall \u2265 {thr:g}), max {top}"


def plot_top_view(path: str | Path, spec: SceneSpec, report: dict, fields: list[str], key: str = "risk_J",
                  n_labels: int = N_LABELS) -> Path:
    """One panel per field: furniture grey, objects coloured by ``key`` (risk_J: fixed log scale in J; p_fall:
    [0, 1]), flagged objects outlined red, the ``n_labels`` riskiest labelled, axes cropped to the objects."""
    path = Path(path)
    n = len(fields)
    fig, axes = plt.subplots(1, n, figsize=(5.4 * n, 5.0), squeeze=False, dpi=DPI)
    by_id = {o["id"]: o for o in report["objects"]}
    thr = float(report.get("config", {}).get("risk", {}).get("flag_p_fall", 0.2))
    feet = [_footprint(o) for o in spec.objects]
    pts = np.vstack(feet + [fu.footprint for fu in spec.furniture] or [np.zeros((1, 2))])
    xlim, ylim = crop_limits(pts, min_pad=0.15)
    labelled = []
    for ax, f in zip(axes[0], fields, strict=True):
        vals = np.array([by_id[o.name][key][f] for o in spec.objects], float)
        flagged = np.array([bool(by_id[o.name]["flagged"][f]) for o in spec.objects], bool)
        cols = risk_rgb(vals) if key == "risk_J" else RISK_CMAP(P_NORM(vals))[:, :3]
        for fu in spec.furniture:
            ax.add_patch(Polygon(fu.footprint, closed=True, fc="0.92", ec="0.6", lw=0.8, zorder=1))
            lo = fu.footprint.min(axis=0)
            ax.text(fu.footprint[:, 0].mean(), lo[1], fu.name, fontsize=6, color="0.5", ha="center",
                    va="bottom", zorder=2)
        for i, foot in enumerate(feet):
            ax.add_patch(Polygon(foot, closed=True, fc=cols[i], ec="#c00000" if flagged[i] else "0.25",
                                 lw=1.6 if flagged[i] else 0.5, zorder=3 + flagged[i]))
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_title(panel_title(f, vals, flagged, thr, key), fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        risk_colorbar(fig, ax, key)
        floor = RISK_VMIN_J if key == "risk_J" else 0.01
        top = [i for i in np.argsort(-vals, kind="stable")[:n_labels] if vals[i] >= floor]
        labelled.append((ax, f, vals, top))
    fig.suptitle(f"{spec.name}: potential falling objects (top view; red outline: flagged)", fontsize=10)
    fig.tight_layout()
    centres = np.array([o.center[:2] for o in spec.objects]).reshape(-1, 2)
    for ax, _, vals, top in labelled:
        texts = [f"{spec.objects[i].name}\n" + (fmt_j(vals[i]) if key == "risk_J" else f"{vals[i]:.2f}")
                 for i in top]
        place_labels(ax, centres[top], texts, avoid=centres)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_savefig_atomic(fig, path, dpi=DPI)
    plt.close(fig)
    return path

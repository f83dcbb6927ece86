"""Host-side figures: a top view of the scene, objects coloured by risk and tagged (like the seed's Fig. 10)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from fallrisk_jax.scene.spec import SceneSpec, circle_polygon, rect_polygon  # noqa: E402


def _footprint(o) -> np.ndarray:
    if o.shape == "box":
        return rect_polygon(o.center[0], o.center[1], o.size[0], o.size[1], o.yaw)
    return circle_polygon(o.center[0], o.center[1], o.size[0] / 2)  # a cylinder's or a sphere's disc


def plot_top_view(path: str | Path, spec: SceneSpec, report: dict, fields: list[str], key: str = "risk_J") -> Path:
    """One panel per field: furniture in grey, objects coloured by ``key`` (log scale), top-3 tagged."""
    path = Path(path)
    n = len(fields)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 5.2), squeeze=False)
    by_id = {o["id"]: o for o in report["objects"]}
    cmap = plt.get_cmap("inferno_r")
    for ax, f in zip(axes[0], fields):
        vals = np.array([by_id[o.name][key][f] for o in spec.objects]) if spec.objects else np.zeros(0)
        vmax = max(float(vals.max()) if len(vals) else 0.0, 1e-6)
        for fu in spec.furniture:
            ax.add_patch(Polygon(fu.footprint, closed=True, fc="0.88", ec="0.55", lw=1, zorder=1))
            c = fu.footprint.mean(axis=0)
            ax.text(c[0], c[1], fu.name, fontsize=6, color="0.45", ha="center", va="center", zorder=2)
        order = np.argsort(-vals) if len(vals) else []
        top = set(list(order[:3]))
        for i, o in enumerate(spec.objects):
            v = vals[i] / vmax
            ax.add_patch(Polygon(_footprint(o), closed=True, fc=cmap(0.1 + 0.9 * v), ec="k", lw=0.5, zorder=3))
            if i in top and vals[i] > 0:
                ax.annotate(f"{o.name}\n{vals[i]:.3g} J" if key == "risk_J" else f"{o.name}\n{vals[i]:.2f}",
                            o.center[:2], xytext=(8, 8), textcoords="offset points", fontsize=7, zorder=4,
                            arrowprops=dict(arrowstyle="-", lw=0.5))
        lo, hi = spec.bounds()
        ax.set_xlim(lo[0] - 0.3, hi[0] + 0.3)
        ax.set_ylim(lo[1] - 0.3, hi[1] + 0.3)
        ax.set_aspect("equal")
        ax.set_title(f"{f}: {key} (max {vmax:.3g})", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, vmax))
        fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.02)
    fig.suptitle(f"{spec.name}: potential falling objects (top view)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

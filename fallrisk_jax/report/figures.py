"""Figures like the seed's Fig. 12: ROC curve, model vs human scatter, split-half scatter (matplotlib Agg)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fallrisk_jax.fitting import metrics
from fallrisk_jax.report.atomic import write_savefig_atomic


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, path: str | Path) -> Path:
    fig.tight_layout()
    write_savefig_atomic(fig, path, dpi=110)
    plt.close(fig)
    return Path(path)


def _diagonal_scatter(plt, x, y, xlabel: str, ylabel: str, title: str):
    """A 4 x 4 inch scatter of shares against shares with the y = x line."""
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.scatter(x, y, s=12, alpha=0.7)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    return fig, ax


def scatter_model_human(p_model, p_human, path: str | Path, title: str = "model vs human") -> Path:
    plt = _plt()
    x, y = np.asarray(p_model, float), np.asarray(p_human, float)
    r = metrics.pearson(x, y) if x.size > 1 else float("nan")
    fig, ax = _diagonal_scatter(plt, x, y, "model p", "human share yes", f"{title}\nPearson r = {r:.3f}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    return _save(plt, fig, path)


def roc_figure(labels, curves: dict, path: str | Path) -> Path:
    """``curves``: {legend name: scores}; one ROC per entry against the same binary labels."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 4))
    for name, s in curves.items():
        fpr, tpr, _ = metrics.roc_curve(labels, s)
        ax.plot(fpr, tpr, label=f"{name} (AUC {metrics.auc(labels, s):.3f})")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.legend(fontsize=7, loc="lower right")
    return _save(plt, fig, path)


def split_half_figure(p_yes, n_raters, path: str | Path, seed: int = 0) -> Path:
    """One random split of each item's raters into halves (binomial reconstruction): half A vs half B."""
    plt = _plt()
    rng = np.random.default_rng(seed)
    p = np.asarray(p_yes, float)
    n = np.asarray(n_raters, int)
    k = np.rint(p * n).astype(int)
    h = n // 2
    ka = rng.hypergeometric(k, n - k, h)
    pa, pb = ka / h, (k - ka) / (n - h)
    fig, _ = _diagonal_scatter(plt, pa, pb, "share yes, half A", "share yes, half B",
                               f"split-half r = {metrics.pearson(pa, pb):.3f}")
    return _save(plt, fig, path)


def reliability_diagram(table: dict, path: str | Path, title: str = "reliability") -> Path:
    """A reliability diagram of ``metrics.reliability_table``: observed frequency (Wilson 95 % bars) against
    mean prediction per bin with the diagonal, and below it the count of each bin."""
    plt = _plt()
    bins = [b for b in table["bins"] if b["count"] > 0]
    fig, (ax, axc) = plt.subplots(2, 1, figsize=(5, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="perfect calibration")
    if bins:
        x = np.array([b["mean_pred"] for b in bins])
        y = np.array([b["observed"] for b in bins])
        lo = np.array([b["observed_ci"][0] for b in bins])
        hi = np.array([b["observed_ci"][1] for b in bins])
        ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o-", ms=4, capsize=3, label="bins (Wilson 95 %)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_ylabel("observed frequency")
    ax.set_title(f"{title}\nBrier {table['brier']:.4f} = REL {table['reliability']:.4f} - RES "
                 f"{table['resolution']:.4f} + UNC {table['uncertainty']:.4f}\n+ within-bin "
                 f"{table['within_bin_variance'] - table['within_bin_covariance']:+.4f} (n = {table['n']})",
                 fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    edges = np.asarray(table["edges"], float)
    counts = [b["count"] for b in table["bins"]]
    axc.bar(edges[:-1], counts, width=np.diff(edges), align="edge", edgecolor="k", lw=0.5)
    axc.set_yscale("symlog", linthresh=1)
    axc.set_xlabel(f"predicted p_fall ({table['binning']} bins)")
    axc.set_ylabel("count")
    return _save(plt, fig, path)

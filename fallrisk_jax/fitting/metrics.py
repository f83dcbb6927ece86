"""Evaluation metrics (host side, numpy only).

ROC / AUC (tie-aware, equal to the Mann-Whitney U statistic / (n_pos n_neg)), TPR at a given FPR, Pearson,
Spearman (average ranks for ties), Kendall tau-b, percentile bootstrap confidence intervals (explicit
``numpy.random.Generator`` or seed), split-half reliability with the Spearman-Brown correction, and
calibration: Wilson intervals, reliability bins, the Brier score with its Murphy / Stephenson decomposition.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np


def _xy(x, y) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same length, got {x.size} and {y.size}")
    return x, y


def _labels_scores(labels, scores) -> tuple[np.ndarray, np.ndarray]:
    lab = np.asarray(labels).ravel().astype(bool)
    s = np.asarray(scores, dtype=float).ravel()
    if lab.shape != s.shape:
        raise ValueError(f"labels and scores must have the same length, got {lab.size} and {s.size}")
    if lab.all() or not lab.any():
        raise ValueError("ROC/AUC need at least one positive and one negative label")
    return lab, s


def rankdata(a) -> np.ndarray:
    """Ranks 1..n with ties given their average rank (like ``scipy.stats.rankdata(method='average')``)."""
    a = np.asarray(a, dtype=float).ravel()
    order = np.argsort(a, kind="mergesort")
    sa = a[order]
    n = a.size
    # boundaries of runs of equal values
    new = np.concatenate([[True], sa[1:] != sa[:-1]])
    idx = np.flatnonzero(new)
    ends = np.concatenate([idx[1:], [n]])
    avg = (idx + ends + 1) / 2.0  # mean of ranks idx+1 .. ends
    run = np.cumsum(new) - 1
    r = np.empty(n)
    r[order] = avg[run]
    return r


def roc_curve(labels, scores) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(fpr, tpr, thresholds)``: one point per distinct score (descending), starting at (0, 0), thr=+inf.

    Tied scores move the curve diagonally (they are one threshold), so the trapezoid area is the tie-aware
    AUC.
    """
    lab, s = _labels_scores(labels, scores)
    order = np.argsort(-s, kind="mergesort")
    s, lab = s[order], lab[order]
    last = np.concatenate([s[1:] != s[:-1], [True]])  # last index of each run of equal scores
    tp = np.cumsum(lab)[last]
    fp = np.cumsum(~lab)[last]
    P, N = lab.sum(), (~lab).sum()
    tpr = np.concatenate([[0.0], tp / P])
    fpr = np.concatenate([[0.0], fp / N])
    thr = np.concatenate([[np.inf], s[last]])
    return fpr, tpr, thr


def auc(labels, scores) -> float:
    """Area under the ROC curve, ties counted 1/2: equals U / (n_pos n_neg) (Mann-Whitney)."""
    lab, s = _labels_scores(labels, scores)
    r = rankdata(s)
    n1 = lab.sum()
    n0 = lab.size - n1
    u = r[lab].sum() - n1 * (n1 + 1) / 2.0
    return float(u / (n1 * n0))


def tpr_at_fpr(labels, scores, fpr_max: float) -> float:
    """Largest TPR reachable at a threshold whose FPR is <= ``fpr_max`` (thresholds are distinct scores;
    tied scores cannot be split, so the result is conservative)."""
    fpr, tpr, _ = roc_curve(labels, scores)
    ok = fpr <= fpr_max + 1e-12
    return float(tpr[ok].max())


def pearson(x, y) -> float:
    x, y = _xy(x, y)
    if x.size < 2:
        raise ValueError("Pearson needs at least 2 points")
    xc, yc = x - x.mean(), y - y.mean()
    den = np.sqrt((xc * xc).sum() * (yc * yc).sum())
    if den == 0:
        return float("nan")  # a constant input has no correlation
    return float(np.clip((xc * yc).sum() / den, -1.0, 1.0))


def spearman(x, y) -> float:
    """Spearman's rho = Pearson of average ranks (ties share their mean rank)."""
    x, y = _xy(x, y)
    return pearson(rankdata(x), rankdata(y))


def kendall_tau_b(x, y) -> float:
    """Kendall's tau-b: (C - D) / sqrt((n0 - n1)(n0 - n2)), ties in x or y excluded from the denominators."""
    x, y = _xy(x, y)
    n = x.size
    if n < 2:
        raise ValueError("Kendall tau needs at least 2 points")
    iu = np.triu_indices(n, k=1)
    dx = np.sign(x[:, None] - x[None, :])[iu]
    dy = np.sign(y[:, None] - y[None, :])[iu]
    s = float((dx * dy).sum())
    nx = float((dx != 0).sum())
    ny = float((dy != 0).sum())
    if nx == 0 or ny == 0:
        return float("nan")
    return s / np.sqrt(nx * ny)


def bootstrap_ci(stat: Callable[..., float], *arrays, n_boot: int = 1000, level: float = 0.95,
                 rng: np.random.Generator | int | None = 0) -> tuple[float, float, float]:
    """Percentile bootstrap: ``(estimate, lo, hi)`` of ``stat(*arrays)`` resampling rows jointly.

    ``rng`` is a ``numpy.random.Generator`` or a seed (default 0: reproducible). Resamples on which ``stat``
    is undefined (raises ValueError or returns NaN, e.g. AUC of a resample with one class) are skipped.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    arrs = [np.asarray(a) for a in arrays]
    n = len(arrs[0])
    if any(len(a) != n for a in arrs):
        raise ValueError("bootstrap arrays must have the same length")
    est = float(stat(*arrs))
    vals = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        try:
            v = float(stat(*[a[idx] for a in arrs]))
        except ValueError:
            continue
        if np.isfinite(v):
            vals.append(v)
    if not vals:
        return est, float("nan"), float("nan")
    a = (1 - level) / 2
    lo, hi = np.quantile(vals, [a, 1 - a])
    return est, float(lo), float(hi)


def spearman_brown(r: float, k: float = 2.0) -> float:
    """Reliability of a test ``k`` times as long as one with reliability ``r``."""
    den = 1 + (k - 1) * r
    return float(k * r / den) if den != 0 else float("nan")


def split_half_reliability(ratings, n_splits: int = 100, rng: np.random.Generator | int | None = 0,
                           corr: str = "pearson") -> dict:
    """Split-half reliability of item means over raters.

    ``ratings``: ``[raters, items]`` (NaN = not rated). Raters are split at random into two halves
    ``n_splits`` times; each time the two halves' item means are correlated (``corr``: pearson or spearman)
    and corrected with Spearman-Brown (k = 2). Returns
    ``{"r_half", "reliability", "reliability_lo", "reliability_hi"}`` (mean and 2.5/97.5 % over splits).
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    R = np.asarray(ratings, dtype=float)
    if R.ndim != 2 or R.shape[0] < 2:
        raise ValueError("ratings must be [raters, items] with at least 2 raters")
    f = pearson if corr == "pearson" else spearman
    rh, rel = [], []
    for _ in range(n_splits):
        perm = rng.permutation(R.shape[0])
        a, b = perm[: R.shape[0] // 2], perm[R.shape[0] // 2:]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ma, mb = np.nanmean(R[a], axis=0), np.nanmean(R[b], axis=0)
        ok = np.isfinite(ma) & np.isfinite(mb)
        if ok.sum() < 3:
            continue
        r = f(ma[ok], mb[ok])
        if not np.isfinite(r):
            continue
        rh.append(r)
        rel.append(spearman_brown(r))
    if not rel:
        return {"r_half": float("nan"), "reliability": float("nan"), "reliability_lo": float("nan"),
                "reliability_hi": float("nan")}
    lo, hi = np.quantile(rel, [0.025, 0.975])
    return {"r_half": float(np.mean(rh)), "reliability": float(np.mean(rel)), "reliability_lo": float(lo),
            "reliability_hi": float(hi)}


def binomial_split_half(p_yes, n_raters, n_splits: int = 100,
                        rng: np.random.Generator | int | None = 0) -> dict:
    """Split-half reliability when only each item's share of "yes" and its rater count are known.

    Each item's raters are rebuilt as ``round(p n)`` yes / rest no answers (order unknown, so raters are not
    matched across items), split at random into halves and the halves' shares correlated, then Spearman-Brown.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    p = np.asarray(p_yes, dtype=float).ravel()
    n = np.asarray(n_raters, dtype=int).ravel()
    k = np.rint(p * n).astype(int)
    rh, rel = [], []
    for _ in range(n_splits):
        h = n // 2
        # yes answers that land in the first half: hypergeometric draw of h raters out of n
        ka = rng.hypergeometric(k, n - k, h)
        pa, pb = ka / h, (k - ka) / (n - h)
        r = pearson(pa, pb)
        if np.isfinite(r) and np.isfinite(spearman_brown(r)):
            rh.append(r)
            rel.append(spearman_brown(r))
    lo, hi = np.quantile(rel, [0.025, 0.975])
    return {"r_half": float(np.mean(rh)), "reliability": float(np.mean(rel)), "reliability_lo": float(lo),
            "reliability_hi": float(hi)}


# ----------------------------------------------------------------------------------------------------------
# calibration: Wilson intervals, reliability bins, the Brier score and its decomposition
# ----------------------------------------------------------------------------------------------------------
def wilson(k: float, n: float, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a share ``k / n`` (``k`` may be fractional: a sum of probabilities).

    ``k = 0`` gives the lower end 0 and ``k = n`` the upper end 1 exactly; ``n <= 0`` gives ``(0, 1)``."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(max(p * (1 - p), 0.0) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k <= 0 else max(0.0, c - h)
    hi = 1.0 if k >= n else min(1.0, c + h)
    return lo, hi


BINNINGS = ("uniform", "quantile")


def bin_index(pred, n_bins: int = 10, binning: str = "uniform") -> tuple[np.ndarray, np.ndarray]:
    """Bin of each prediction in [0, 1] and the bin edges ``[n_bins + 1]``.

    ``uniform``: equal-width bins over [0, 1], each closed on the left (the last also on the right).
    ``quantile``: edges at the predictions' quantiles, so bins hold about equal counts; tied predictions never
    straddle two bins (repeated edges are merged, so there can be fewer bins than asked for)."""
    f = np.asarray(pred, dtype=float).ravel()
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    if binning == "uniform":
        edges = np.linspace(0.0, 1.0, n_bins + 1)
    elif binning == "quantile":
        q = np.quantile(f, np.linspace(0.0, 1.0, n_bins + 1)) if f.size else np.array([0.0, 1.0])
        edges = np.unique(q)
        if edges.size == 1:
            edges = np.array([edges[0], edges[0]])
    else:
        raise ValueError(f"binning must be one of {BINNINGS}, got {binning!r}")
    if binning == "uniform":  # floor(f n), not a search of the rounded edges: 0.6 lands in bin 6 of 10
        idx = np.floor(f * n_bins).astype(int)
    else:
        idx = np.searchsorted(edges, f, side="right") - 1
    return np.clip(idx, 0, edges.size - 2), edges


def brier_decomposition(pred, outcome, idx) -> dict:
    """The Brier score ``mean (f - o)^2`` of predictions ``f`` against outcomes ``o`` in [0, 1] and its
    decomposition over the bins ``idx``.

    ``o`` may be a probability (an object's simulated P(fall)) rather than 0/1; with ``o_k`` and ``f_k`` the
    means over bin k (``n_k`` members, N in all, ``o`` the mean outcome):

    * reliability ``REL = sum_k n_k (f_k - o_k)^2 / N``, resolution ``RES = sum_k n_k (o_k - o)^2 / N``,
    * uncertainty ``UNC = mean (o_i - o)^2`` (the outcomes' variance; ``o (1 - o)`` for 0/1 outcomes, so
      this is Murphy's 1973 decomposition there),
    * within-bin terms (Stephenson et al. 2008) ``WBV = sum_k sum_i (f_i - f_k)^2 / N`` and
      ``WBC = 2 sum_k sum_i (f_i - f_k)(o_i - o_k) / N``,

    and ``brier = REL - RES + UNC + WBV - WBC`` exactly; where the predictions take one value per bin WBV and
    WBC vanish and ``brier = REL - RES + UNC``. ``brier_trials = brier + mean o_i (1 - o_i)`` is the expected
    Brier score against the single trials' 0/1 outcomes when ``o`` is each object's fall probability."""
    f, o = _xy(pred, outcome)
    idx = np.asarray(idx, dtype=int).ravel()
    if idx.shape != f.shape:
        raise ValueError(f"idx must have one bin per prediction, got {idx.size} for {f.size}")
    if f.size == 0:
        raise ValueError("the Brier score needs at least one prediction")
    n = f.size
    bins = np.unique(idx)
    om = o.mean()
    rel = res = wbv = wbc = 0.0
    for b in bins:
        m = idx == b
        fk, ok = f[m].mean(), o[m].mean()
        rel += m.sum() * (fk - ok) ** 2
        res += m.sum() * (ok - om) ** 2
        wbv += ((f[m] - fk) ** 2).sum()
        wbc += 2 * ((f[m] - fk) * (o[m] - ok)).sum()
    brier = float(((f - o) ** 2).mean())
    return {"brier": brier, "reliability": rel / n, "resolution": res / n,
            "uncertainty": float(((o - om) ** 2).mean()), "within_bin_variance": wbv / n,
            "within_bin_covariance": wbc / n, "brier_trials": brier + float((o * (1 - o)).mean()), "n": n}


def reliability_table(pred, outcome, n_bins: int = 10, binning: str = "uniform",
                      z: float = 1.959963984540054) -> dict:
    """Binned predictions against outcomes: ``{"binning", "edges", "bins": [...], **brier_decomposition}``.

    Each bin (empty ones included for uniform bins): ``lo``, ``hi``, ``count``, ``mean_pred``, ``observed``
    (mean outcome) and its Wilson interval ``observed_ci`` with the bin's members as the sample (k = the sum
    of their outcomes, n = their count; for probabilistic outcomes this treats each object as one draw)."""
    f, o = _xy(pred, outcome)
    idx, edges = bin_index(f, n_bins, binning)
    rows = []
    for b in range(edges.size - 1):
        m = idx == b
        c = int(m.sum())
        k = float(o[m].sum())
        lo, hi = wilson(k, c, z) if c else (float("nan"), float("nan"))
        rows.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "count": c,
                     "mean_pred": float(f[m].mean()) if c else float("nan"),
                     "observed": k / c if c else float("nan"), "observed_ci": [lo, hi]})
    return {"binning": binning, "edges": [float(e) for e in edges], "bins": rows,
            **brier_decomposition(f, o, idx)}

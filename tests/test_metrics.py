"""Metrics against scipy.stats references and a hand-computed ROC."""
import numpy as np
import pytest
from scipy import stats

from fallrisk_jax.fitting import metrics as M


def test_roc_hand_computed():
    # scores (desc): 0.9 P, 0.8 N, 0.8 P (tie), 0.5 N, 0.3 P, 0.1 N  -> P=3, N=3
    labels = [1, 0, 1, 0, 1, 0]
    scores = [0.9, 0.8, 0.8, 0.5, 0.3, 0.1]
    fpr, tpr, thr = M.roc_curve(labels, scores)
    np.testing.assert_allclose(fpr, [0, 0, 1 / 3, 2 / 3, 2 / 3, 1])
    np.testing.assert_allclose(tpr, [0, 1 / 3, 2 / 3, 2 / 3, 1, 1])
    np.testing.assert_allclose(thr, [np.inf, 0.9, 0.8, 0.5, 0.3, 0.1])
    # pairs (P>N): 0.9 beats 3; 0.8 ties 0.8 (1/2), beats 0.5, 0.1; 0.3 beats 0.1 -> (3 + 2.5 + 1) / 9
    assert M.auc(labels, scores) == pytest.approx(6.5 / 9)
    assert np.trapezoid(tpr, fpr) == pytest.approx(6.5 / 9)
    assert M.tpr_at_fpr(labels, scores, 0.0) == pytest.approx(1 / 3)
    assert M.tpr_at_fpr(labels, scores, 0.5) == pytest.approx(2 / 3)
    assert M.tpr_at_fpr(labels, scores, 2 / 3) == pytest.approx(1.0)


def test_auc_equals_mann_whitney_with_ties():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = rng.integers(5, 60)
        lab = rng.uniform(size=n) < 0.4
        if lab.all() or not lab.any():
            continue
        s = np.round(rng.normal(size=n) + lab, 1)  # rounding makes ties
        u = stats.mannwhitneyu(s[lab], s[~lab], alternative="two-sided").statistic
        assert M.auc(lab, s) == pytest.approx(u / (lab.sum() * (~lab).sum()))
        fpr, tpr, _ = M.roc_curve(lab, s)
        assert np.trapezoid(tpr, fpr) == pytest.approx(M.auc(lab, s))


def test_auc_needs_both_classes():
    with pytest.raises(ValueError):
        M.auc([1, 1, 1], [0.1, 0.2, 0.3])


@pytest.mark.parametrize("seed", range(5))
def test_correlations_match_scipy(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 6, 40).astype(float)  # heavy ties
    y = x + rng.integers(0, 4, 40)
    y[:10] = 0.0
    assert M.pearson(x, y) == pytest.approx(stats.pearsonr(x, y)[0], abs=1e-12)
    assert M.spearman(x, y) == pytest.approx(stats.spearmanr(x, y)[0], abs=1e-12)
    assert M.kendall_tau_b(x, y) == pytest.approx(stats.kendalltau(x, y, variant="b")[0], abs=1e-12)
    np.testing.assert_allclose(M.rankdata(y), stats.rankdata(y, method="average"))


def test_constant_input_gives_nan():
    assert np.isnan(M.spearman([1, 1, 1], [1, 2, 3]))
    assert np.isnan(M.kendall_tau_b([1, 1, 1], [1, 2, 3]))


def test_bootstrap_ci_matches_scipy_and_is_seeded():
    rng = np.random.default_rng(0)
    x = rng.normal(2.0, 1.0, 200)
    est, lo, hi = M.bootstrap_ci(np.mean, x, n_boot=2000, rng=np.random.default_rng(1))
    ref = stats.bootstrap((x,), np.mean, n_resamples=2000, method="percentile",
                          random_state=np.random.default_rng(2)).confidence_interval
    assert est == pytest.approx(x.mean())
    assert lo == pytest.approx(ref.low, abs=0.03) and hi == pytest.approx(ref.high, abs=0.03)
    assert lo < x.mean() < hi
    assert M.bootstrap_ci(np.mean, x, n_boot=200, rng=5) == M.bootstrap_ci(np.mean, x, n_boot=200, rng=5)
    # a paired statistic resamples rows jointly
    y = x + rng.normal(0, 0.1, 200)
    e, lo, hi = M.bootstrap_ci(M.spearman, x, y, n_boot=300, rng=1)
    assert lo <= e <= hi and lo > 0.9


def test_spearman_brown_and_split_half():
    assert M.spearman_brown(0.5) == pytest.approx(2 / 3)
    assert M.spearman_brown(0.5, 3) == pytest.approx(0.75)
    rng = np.random.default_rng(0)
    true = rng.normal(size=30)
    noisy = true[None, :] + rng.normal(0, 1.0, (40, 30))
    pure = rng.normal(0, 1.0, (40, 30))
    r_sig = M.split_half_reliability(noisy, n_splits=50, rng=1)
    r_noise = M.split_half_reliability(pure, n_splits=50, rng=1)
    # classical test theory: item-mean reliability over 40 raters = 40 var_t / (40 var_t + var_e)
    vt = np.var(true, ddof=1)
    expected = 40 * vt / (40 * vt + 1.0)
    assert r_sig["reliability"] == pytest.approx(expected, abs=0.05)
    assert abs(r_noise["reliability"]) < 0.4
    assert r_sig["reliability"] == pytest.approx(M.spearman_brown(r_sig["r_half"]), abs=0.02)


def test_binomial_split_half():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, 100)
    n = np.full(100, 86)
    out = M.binomial_split_half(p, n, n_splits=50, rng=0)
    assert 0.9 < out["reliability"] <= 1.0
    # every item truly 0.5: the observed shares differ by sampling only, so the halves do not agree
    flat = M.binomial_split_half(rng.binomial(86, 0.5, 100) / 86, n, n_splits=50, rng=0)
    assert abs(flat["reliability"]) < 0.4


# -- calibration -------------------------------------------------------------------------------------------
def test_wilson_matches_scipy_and_takes_fractional_counts():
    for k, n in [(0, 8), (5, 10), (10, 10), (3, 200), (137, 200)]:
        ci = stats.binomtest(k, n).proportion_ci(method="wilson")
        assert M.wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    # a fractional count lies between its integer neighbours
    lo, hi = M.wilson(1.4, 2)
    assert M.wilson(1, 2)[0] < lo < M.wilson(2, 2)[0] and M.wilson(1, 2)[1] < hi <= 1.0
    assert M.wilson(0, 0) == (0.0, 1.0)


def test_brier_decomposition_hand_computed():
    # bins (10 equal-width): 0.1, 0.1 -> bin 1; 0.6, 0.6 -> bin 6; 0.9 -> bin 9; outcomes are probabilities
    f = [0.1, 0.1, 0.6, 0.6, 0.9]
    o = [0.0, 0.2, 1.0, 0.4, 1.0]
    t = M.reliability_table(f, o, n_bins=10)
    # brier = (0.01 + 0.01 + 0.16 + 0.04 + 0.01) / 5; o bar = 0.52
    assert t["brier"] == pytest.approx(0.046, abs=1e-12)
    # REL = (2 (0.1 - 0.1)^2 + 2 (0.6 - 0.7)^2 + (0.9 - 1)^2) / 5
    assert t["reliability"] == pytest.approx(0.006, abs=1e-12)
    # RES = (2 (0.1 - 0.52)^2 + 2 (0.7 - 0.52)^2 + (1 - 0.52)^2) / 5
    assert t["resolution"] == pytest.approx(0.1296, abs=1e-12)
    # UNC = variance of the outcomes = (0.52^2 + 0.32^2 + 0.48^2 + 0.12^2 + 0.48^2) / 5
    assert t["uncertainty"] == pytest.approx(0.1696, abs=1e-12)
    assert t["within_bin_variance"] == 0.0 and t["within_bin_covariance"] == 0.0
    # expected Brier score against 0/1 trial outcomes: + mean o (1 - o) = (0.16 + 0.24) / 5
    assert t["brier_trials"] == pytest.approx(0.126, abs=1e-12)
    counts = [b["count"] for b in t["bins"]]
    assert counts == [0, 2, 0, 0, 0, 0, 2, 0, 0, 1]
    b6 = t["bins"][6]
    assert b6["lo"] == pytest.approx(0.6) and b6["mean_pred"] == pytest.approx(0.6)
    assert b6["observed"] == pytest.approx(0.7) and b6["observed_ci"] == list(M.wilson(1.4, 2))
    assert np.isnan(t["bins"][0]["observed"])


def test_binary_outcomes_give_murphys_uncertainty():
    rng = np.random.default_rng(3)
    o = (rng.uniform(size=300) < 0.3).astype(float)
    f = np.round(rng.uniform(size=300), 1)
    d = M.brier_decomposition(f, o, M.bin_index(f, 10)[0])
    assert d["uncertainty"] == pytest.approx(o.mean() * (1 - o.mean()), abs=1e-12)
    assert d["brier_trials"] == pytest.approx(d["brier"], abs=1e-12)


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("binning", M.BINNINGS)
def test_decomposition_sums_to_brier(seed, binning):
    """Property: REL - RES + UNC + WBV - WBC is the Brier score for any predictions and outcomes in [0, 1];
    where the predictions take one value per bin, REL - RES + UNC alone is (to rounding)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 200))
    n_bins = int(rng.integers(1, 15))
    o = rng.uniform(size=n) if seed % 2 else (rng.uniform(size=n) < rng.uniform()).astype(float)
    f = rng.uniform(size=n) ** 2
    d = M.brier_decomposition(f, o, M.bin_index(f, n_bins, binning)[0])
    assert d["brier"] == pytest.approx(((f - o) ** 2).mean(), abs=1e-15)
    total = d["reliability"] - d["resolution"] + d["uncertainty"]
    within = d["within_bin_variance"] - d["within_bin_covariance"]
    assert d["brier"] == pytest.approx(total + within, abs=1e-12)
    # one value per bin: replace each prediction by a value drawn for its bin
    idx, _ = M.bin_index(f, n_bins, binning)
    g = rng.uniform(size=idx.max() + 1)[idx]
    d = M.brier_decomposition(g, o, idx)
    assert d["within_bin_variance"] == pytest.approx(0.0, abs=1e-15)
    assert d["brier"] == pytest.approx(d["reliability"] - d["resolution"] + d["uncertainty"], abs=1e-12)


def test_bins_uniform_and_quantile():
    f = np.array([0.0, 0.05, 0.1, 0.1, 0.1, 0.5, 0.95, 1.0])
    idx, edges = M.bin_index(f, 10)
    assert list(idx) == [0, 0, 1, 1, 1, 5, 9, 9] and len(edges) == 11
    idx, edges = M.bin_index(f, 4, "quantile")
    # ties never straddle a bin edge: the three 0.1 share a bin
    assert len(set(idx[2:5])) == 1 and np.all(np.diff(idx) >= 0)
    idx, edges = M.bin_index(np.zeros(5), 10, "quantile")
    assert list(idx) == [0] * 5 and len(edges) == 2
    with pytest.raises(ValueError, match="binning"):
        M.bin_index(f, 4, "kmeans")
    with pytest.raises(ValueError, match="n_bins"):
        M.bin_index(f, 0)

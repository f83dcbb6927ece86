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

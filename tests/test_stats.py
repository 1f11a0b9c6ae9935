"""The paired statistics behind every verdict (selflearn.runs.stats)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest

from selflearn.core.errors import UserError
from selflearn.runs import stats as S


def test_constant_difference_gives_a_point_interval_and_supported():
    a, b = np.arange(20.0) + 3.0, np.arange(20.0)
    iv = S.paired_bootstrap(a, b, resamples=500)
    assert iv.estimate == pytest.approx(3.0) and iv.low == pytest.approx(3.0) and iv.high == pytest.approx(3.0)
    assert S.verdict(iv).label == S.SUPPORTED
    assert S.verdict(iv, higher_is_better=False).label == S.CONTRADICTED


def test_pairing_cancels_shared_seed_effects():
    """Large per-seed variation shared by both methods must not widen the interval of the difference."""
    rng = np.random.default_rng(1)
    base = 100.0 * rng.standard_normal(50)
    a, b = base + 1.0 + 0.1 * rng.standard_normal(50), base + 0.1 * rng.standard_normal(50)
    iv = S.paired_bootstrap(a, b, resamples=2000)
    assert 0.9 < iv.low < iv.estimate < iv.high < 1.1
    assert S.verdict(iv).label == S.SUPPORTED


def test_percentile_interval_matches_a_direct_bootstrap():
    rng = np.random.default_rng(2)
    d = rng.normal(0.5, 1.0, 40)
    iv = S.paired_bootstrap(d, np.zeros(40), resamples=4000, seed=7)
    idx = np.random.default_rng(7).integers(40, size=(4000, 40))
    ref = np.quantile(d[idx].mean(axis=1), [0.025, 0.975])
    assert iv.estimate == pytest.approx(d.mean())
    assert (iv.low, iv.high) == pytest.approx(tuple(ref))


def test_reproducible_with_the_same_seed_and_different_with_another():
    rng = np.random.default_rng(3)
    a, b = rng.random(30) < 0.6, rng.random(30) < 0.4
    one, two = S.success_difference(a, b, seed=11), S.success_difference(a, b, seed=11)
    assert one == two
    x, y = rng.random(30), rng.random(30)
    other = S.return_difference(x, y, seed=12)
    assert other != S.return_difference(x, y, seed=13)


def test_a_difference_within_noise_is_not_called_supported():
    """49 % against 50 % on 100 seeds (the kind of margin once reported as a result)."""
    rng = np.random.default_rng(4)
    a = np.zeros(100, bool); a[rng.permutation(100)[:49]] = True
    b = np.zeros(100, bool); b[rng.permutation(100)[:50]] = True
    iv, mc, v = S.compare_success(a, b)
    assert iv.estimate == pytest.approx(-0.01)
    assert iv.contains_zero() and v.label == S.WITHIN_NOISE
    assert mc.p_value > 0.5
    assert "points" in v.text and "CI" in v.text and "McNemar" in v.text
    # and not the other way round either
    assert S.verdict(S.success_difference(b, a)).label == S.WITHIN_NOISE


def test_a_real_difference_is_called_supported():
    rng = np.random.default_rng(5)
    a, b = rng.random(100) < 0.85, rng.random(100) < 0.45
    iv, mc, v = S.compare_success(a, b)
    assert iv.low > 0 and v.label == S.SUPPORTED
    assert mc.p_value < 0.01


def test_budgets_are_averaged_per_seed_not_as_independent_samples():
    """Identical budgets (fully correlated) give the one-budget interval, not one sqrt(k) narrower."""
    rng = np.random.default_rng(6)
    a, b = (rng.random(60) < 0.6).astype(float), (rng.random(60) < 0.5).astype(float)
    one = S.paired_bootstrap(a, b, seed=0)
    six = S.paired_bootstrap(np.tile(a[:, None], 6), np.tile(b[:, None], 6), seed=0)
    assert six.estimate == pytest.approx(one.estimate)
    assert (six.low, six.high) == pytest.approx((one.low, one.high))
    naive_se = math.sqrt(6 * (np.std(a - b, ddof=1) / math.sqrt(60)) ** 2) / 6
    assert (six.high - six.low) > 2 * 1.96 * naive_se * 1.5  # far wider than the old sqrt(sum se^2)/n


def test_steps_are_compared_only_where_both_succeeded():
    steps_a = np.array([10, 12, 30, 30, 8.0])
    steps_b = np.array([14, 15, 9, 30, 30.0])
    succ_a = np.array([1, 1, 0, 0, 1], bool)
    succ_b = np.array([1, 1, 1, 0, 0], bool)
    iv = S.steps_difference(steps_a, succ_a, steps_b, succ_b, resamples=200)
    assert iv.n == 2 and iv.estimate == pytest.approx(((10 - 14) + (12 - 15)) / 2)
    assert S.verdict(iv, higher_is_better=False).label == S.WITHIN_NOISE  # two seeds are no evidence


def test_steps_over_budgets_average_the_per_budget_paired_means():
    sa = np.array([[1, 1], [1, 0], [1, 1]], bool)
    sb = np.array([[1, 1], [1, 1], [0, 1]], bool)
    ta = np.array([[10, 20], [10, 30], [5, 18.0]])
    tb = np.array([[12, 21], [16, 25], [9, 20.0]])
    iv = S.steps_difference(ta, sa, tb, sb, resamples=100)
    # budget 0: seeds 0, 1 -> (-2 - 6) / 2 = -4; budget 1: seeds 0, 2 -> (-1 - 2) / 2 = -1.5
    assert iv.estimate == pytest.approx((-4 - 1.5) / 2)


@pytest.mark.parametrize("b,c", [(10, 2), (0, 0), (7, 7), (0, 9), (25, 13), (3, 40)])
def test_mcnemar_matches_the_exact_binomial_reference(b, c):
    sa = np.array([True] * b + [False] * c + [True] * 5 + [False] * 4)
    sb = np.array([False] * b + [True] * c + [True] * 5 + [False] * 4)
    mc = S.mcnemar_exact(sa, sb)
    assert (mc.a_only, mc.b_only) == (b, c)
    ref = 1.0 if b + c == 0 else binomtest(min(b, c), b + c, 0.5, alternative="two-sided").pvalue
    assert mc.p_value == pytest.approx(ref, rel=1e-9)


def test_mcnemar_known_value():
    sa = np.array([1] * 10 + [0] * 2, bool)
    assert S.mcnemar_exact(sa, ~sa).p_value == pytest.approx(2 * (1 + 12 + 66) / 4096)


def test_bad_input_is_one_clear_error():
    with pytest.raises(UserError, match="same shape"):
        S.paired_bootstrap(np.zeros(3), np.zeros(4))
    with pytest.raises(UserError, match="level"):
        S.paired_bootstrap(np.zeros(3), np.zeros(3), level=1.5)
    with pytest.raises(UserError, match="one budget"):
        S.mcnemar_exact(np.zeros((3, 2)), np.zeros((3, 2)))


def test_nothing_comparable_is_within_noise_not_a_crash():
    iv = S.steps_difference([5, 6], [1, 0], [7, 8], [0, 1])
    assert iv.n == 0 and S.verdict(iv).label == S.WITHIN_NOISE


def test_one_seed_is_never_a_verdict():
    iv = S.paired_bootstrap([3.0], [1.0])
    assert iv.estimate == 2.0 and math.isnan(iv.low)
    assert S.verdict(iv).label == S.WITHIN_NOISE


def test_three_seeds_that_agree_are_still_within_noise():
    """A point bootstrap interval from 3 seeds is not evidence: the sign-flip p is 0.25 at best."""
    iv = S.paired_bootstrap([1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    assert (iv.low, iv.high) == (1.0, 1.0)
    assert iv.p_value == pytest.approx(0.25)
    assert S.verdict(iv).label == S.WITHIN_NOISE


def test_sign_flip_p_matches_enumeration_and_is_small_for_a_real_difference():
    d = np.array([0.5, -0.2, 0.9, 0.4, 0.1])
    pats = 1.0 - 2.0 * ((np.arange(32)[:, None] >> np.arange(5)) & 1)
    ref = np.mean(np.abs((pats * d).mean(axis=1)) >= abs(d.mean()) - 1e-12)
    assert S.sign_flip_p(d) == pytest.approx(ref)
    rng = np.random.default_rng(9)
    assert S.sign_flip_p(rng.normal(1.0, 1.0, 60)) < 0.001

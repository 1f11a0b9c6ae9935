"""Power, effect size and select-then-confirm statistics (selflearn.runs.stats, issue 29).

Coverage is measured by simulation with fixed seeds; the bounds leave several Monte Carlo standard
errors of room around the long-run values (3000-repetition runs: plain BCa 0.90 at n = 10 and 0.92-0.93 at
n = 20, expanded BCa 0.94 at both, min..max of 3 draws 0.75 in theory).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.stats import bootstrap

from selflearn.core.errors import UserError
from selflearn.runs import stats as S

MU = 0.5  # true mean of the simulated paired differences


def _coverage(n: int, reps: int, interval, seed: int) -> float:
    gen = np.random.default_rng(seed)
    hits = 0
    for r in range(reps):
        d = gen.normal(MU, 1.0, n)
        low, high = interval(d, r)
        hits += low <= MU <= high
    return hits / reps


def _bca(expand: bool):
    def f(d, r):
        iv = S.bca_interval(d, 0.95, 2000, r, expand=expand)
        return iv.low, iv.high
    return f


# ---- the interval ---------------------------------------------------------------------------------
def test_bca_coverage_n20_is_near_nominal():
    assert 0.90 <= _coverage(20, 1000, _bca(False), seed=11) <= 0.99


def test_expanded_bca_coverage_n10_is_near_nominal():
    assert 0.90 <= _coverage(10, 1000, _bca(True), seed=12) <= 0.99


def test_plain_bca_n10_undercovers_slightly_but_far_less_than_min_max_of_three():
    """Plain BCa of a mean with 10 seeds covers ~0.90 at nominal 0.95 (z for t, sd with 1/n): reported, not
    hidden. The interval issue 29 found (min..max of 3 per-seed differences; the current paired percentile
    bootstrap with 3 seeds is exactly that) covers 1 - 2/2^3 = 0.75."""
    plain = _coverage(10, 1000, _bca(False), seed=13)
    assert 0.86 <= plain <= 0.99
    min_max_3 = _coverage(3, 1000, lambda d, r: (d.min(), d.max()), seed=14)
    assert abs(min_max_3 - 0.75) < 0.05
    current_3 = _coverage(3, 600, lambda d, r: (lambda iv: (iv.low, iv.high))(
        S.paired_bootstrap(d, np.zeros(3), resamples=2000, seed=r)), seed=15)
    assert current_3 < 0.80
    assert plain > min_max_3 + 0.08 and plain > current_3 + 0.08


def test_bca_matches_scipy_on_continuous_data():
    d = np.random.default_rng(3).gamma(2.0, 1.0, 20)  # skewed: the acceleration matters
    ours = S.bca_interval(d, 0.95, 20_000, 1)
    ref = bootstrap((d,), np.mean, method="BCa", n_resamples=20_000, rng=1).confidence_interval
    assert ours.estimate == pytest.approx(d.mean())
    assert ours.low == pytest.approx(ref.low, abs=0.03) and ours.high == pytest.approx(ref.high, abs=0.03)
    pct = S.paired_bootstrap(d, np.zeros(20), resamples=20_000, seed=1)
    assert ours.high - pct.high > 0.0  # right skew: BCa shifts the interval right of the percentile one


def test_bca_falls_back_to_percentile_when_all_differences_equal():
    iv = S.bca_interval([0.2] * 8, resamples=500)
    assert (iv.low, iv.high, iv.estimate) == pytest.approx((0.2, 0.2, 0.2))
    assert iv.method.startswith("percentile") and "all differences equal" in iv.method
    one = S.bca_interval([1.0])
    assert one.n == 1 and math.isnan(one.low) and math.isnan(one.high)


def test_bca_is_deterministic_for_a_seed():
    d = np.random.default_rng(4).normal(0.3, 1.0, 12)
    a, b = S.bca_interval(d, rng=7), S.bca_interval(d, rng=7)
    assert (a.low, a.high, a.estimate, a.method) == (b.low, b.high, b.estimate, b.method)
    c = S.bca_interval(d, rng=np.random.default_rng(7))
    assert (c.low, c.high) == (a.low, a.high)
    assert S.bca_interval(d, rng=8).low != a.low
    assert S.exact_permutation_p(np.ones(25), resamples=999, rng=3) == \
        S.exact_permutation_p(np.ones(25), resamples=999, rng=3)


# ---- the exact test -------------------------------------------------------------------------------
def _brute_p(d) -> float:
    d = np.asarray(d, dtype=float)
    obs = abs(d.sum())
    pats = list(itertools.product((-1.0, 1.0), repeat=len(d)))
    return sum(abs(np.dot(s, d)) >= obs - 1e-9 for s in pats) / len(pats)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
def test_exact_p_equals_brute_force_enumeration(n):
    gen = np.random.default_rng(n)
    for d in (gen.normal(0.4, 1.0, n), gen.integers(-2, 3, n).astype(float)):  # continuous; ties and zeros
        p = S.exact_permutation_p(d)
        assert p == pytest.approx(_brute_p(d))
        assert p == pytest.approx(S.sign_flip_p(d))  # the existing test agrees where both are exact


def test_min_attainable_p_and_seeds_needed():
    assert S.min_attainable_p(3) == 0.25 and S.min_attainable_p(1) == 1.0 and S.min_attainable_p(0) == 1.0
    assert S.min_attainable_p(10) == 2 / 1024
    assert S.exact_permutation_p([1.0, 2.0, 3.0]) == 0.25  # 3 seeds, all one way: the best p there is
    assert S.seeds_needed(0.05) == 6 and S.seeds_needed(0.01) == 8 and S.seeds_needed(0.25) == 4


def test_ten_consistent_seeds_reach_significance_three_never_do():
    d10 = 0.2 + 0.05 * np.random.default_rng(5).random(10)
    assert S.exact_permutation_p(d10) == 2 / 1024 < 0.05
    assert S.three_way_verdict(d10) == S.DISAGREE
    assert S.three_way_verdict(d10, higher_is_better=False) == S.WITHIN_NOISE  # ours is the worse one
    assert S.three_way_verdict([5.0, 6.0, 7.0]) == S.WITHIN_NOISE  # huge effect, 3 seeds: p = 0.25


def test_monte_carlo_p_above_the_exact_limit():
    p = S.exact_permutation_p(np.ones(25), resamples=999, rng=0)
    assert p == pytest.approx(1 / 1000)  # no random pattern reaches |sum| = 25 by chance here
    noise = np.random.default_rng(6).normal(0.0, 1.0, 30)
    assert S.exact_permutation_p(noise) > 0.05


# ---- multiplicity and effect size -----------------------------------------------------------------
def test_holm_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 -> 4 * 0.005, 3 * 0.01, 2 * 0.03, max(0.06, 1 * 0.04)
    assert S.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert S.holm([0.5, 0.6]) == pytest.approx([1.0, 1.0])  # capped at 1, monotone
    assert S.holm({"x": 0.02, "y": 0.01}) == pytest.approx({"x": 0.02, "y": 0.02})
    assert S.holm([]) == []
    with pytest.raises(UserError):
        S.holm([0.1, float("nan")])


def test_cohens_dz_and_hedges():
    assert S.cohens_dz([1, 2, 3, 4, 5]) == pytest.approx(3.0 / math.sqrt(2.5))
    assert S.cohens_dz([2.0, 2.0, 2.0]) == math.inf and S.cohens_dz([-1.0, -1.0]) == -math.inf
    assert S.cohens_dz([0.0, 0.0, 0.0]) is None and S.cohens_dz([1.0]) is None
    assert S.hedges_correction(10) == pytest.approx(1 - 3 / (4 * 9 - 1), abs=2e-3)
    assert S.hedges_correction(5) == pytest.approx(1.0 / (math.sqrt(2.0) * math.gamma(1.5)))  # df = 4
    assert S.hedges_gz([1, 2, 3, 4, 5]) == pytest.approx(S.hedges_correction(5) * 3.0 / math.sqrt(2.5))
    assert math.isnan(S.hedges_correction(2)) and S.hedges_gz([1.0, 2.0]) is None


# ---- select on some seeds, confirm on others ------------------------------------------------------
SEL, CONF = list(range(10)), list(range(10, 20))


def _table(**cols) -> dict:
    return {name: dict(enumerate(map(float, vals))) for name, vals in cols.items()}


def _noise(seed: int, scale: float = 0.05) -> np.ndarray:
    return scale * np.random.default_rng(seed).standard_normal(20)


def test_verdict_agree_when_our_pick_is_the_papers():
    t = _table(paper=1.0 + _noise(1), b=0.6 + _noise(2), c=0.5 + _noise(3))
    r = S.split_select_confirm(t, SEL, CONF, reference="paper")
    assert r.winner == "paper" and r.runner_up == "b" and r.confirmation_best == "paper"
    assert r.verdict == S.AGREE and np.all(r.reference_diffs == 0.0)
    assert r.interval.low > 0.0 and r.p_value == 2 / 1024 and r.effect_size > 2.0


def test_verdict_disagree_when_ours_is_clearly_better_on_fresh_seeds():
    base = 1.0 + _noise(4)
    t = _table(paper=base, ours=base + 0.3 + _noise(5), weak=0.2 + _noise(6))
    r = S.split_select_confirm(t, SEL, CONF, reference="paper")
    assert (r.winner, r.runner_up) == ("ours", "paper")
    assert r.verdict == S.DISAGREE and r.interval.low > 0.0 and r.p_value < 0.05
    assert "BCa" in r.interval.text() and "sign-flip p" in r.interval.text()
    # lower is better: the same table read as costs makes "weak" the winner, and the paper's pick is worse
    r_cost = S.split_select_confirm(t, SEL, CONF, higher_is_better=False, reference="paper")
    assert r_cost.winner == "weak" and r_cost.verdict == S.DISAGREE and np.all(r_cost.diffs > 0)


def test_verdict_within_noise_when_the_lead_does_not_reappear():
    paper = 1.0 + _noise(7)
    lead = np.r_[np.full(10, 0.1), np.tile([0.1, -0.1], 5)]  # ahead while choosing, even afterwards
    t = _table(paper=paper, a=paper + lead)
    r = S.split_select_confirm(t, SEL, CONF, reference="paper")
    assert r.winner == "a" and r.verdict == S.WITHIN_NOISE
    assert r.interval.contains_zero() and r.p_value == 1.0 and abs(r.effect_size) < 1e-9


def test_selection_winner_differs_from_confirmation_best():
    """The point of select-then-confirm: "lucky" leads by 0.2 on the seeds that chose it and trails by 0.2
    on fresh seeds; scored on its own selection seeds it would look like a clear, significant winner."""
    steady = 1.0 + _noise(8)
    lucky = steady + np.r_[np.full(10, 0.2), np.full(10, -0.2)] + _noise(9, 0.02)
    t = _table(steady=steady, lucky=lucky)
    in_sample = lucky[:10] - steady[:10]
    assert S.three_way_verdict(in_sample) == S.DISAGREE  # chosen and scored on the same seeds
    r = S.split_select_confirm(t, SEL, CONF, reference="steady")
    assert r.winner == "lucky" and r.confirmation_best == "steady"
    assert r.interval.estimate < 0.0 and r.interval.high < 0.0
    assert r.verdict == S.WITHIN_NOISE  # the paper's pick is better, not worse
    cf = S.cross_fit(t, SEL, CONF, reference="steady")
    assert not cf.same_winner and cf.winner is None and not cf.confirmed and cf.verdict == S.WITHIN_NOISE


def test_winners_curse_under_the_null_is_removed_by_confirmation():
    """Six equal candidates: the in-sample lead of the best over the runner-up is always > 0, the confirmed
    lead averages about 0, and "disagree" against a fixed candidate stays rare (it needs p < 0.05)."""
    gen = np.random.default_rng(10)
    in_leads, out_leads, disagree = [], [], 0
    for rep in range(150):
        cols = {f"m{k}": gen.normal(0.0, 1.0, 20) for k in range(6)}
        r = S.split_select_confirm(_table(**cols), SEL, CONF, reference="m0", resamples=1000, rng=rep)
        in_leads.append(r.selection_means[r.winner] - r.selection_means[r.runner_up])
        out_leads.append(r.interval.estimate)
        disagree += r.verdict == S.DISAGREE
    assert min(in_leads) > 0.0
    assert abs(np.mean(out_leads)) < 0.15 < np.mean(in_leads)
    assert disagree / 150 <= 0.06


def test_cross_fit_confirms_a_winner_found_both_ways():
    base = 1.0 + _noise(11)
    t = _table(paper=base, ours=base + 0.3 + _noise(12), weak=0.2 + _noise(13))
    cf = S.cross_fit(t, SEL, CONF, reference="paper")
    assert cf.same_winner and cf.winner == "ours" and cf.confirmed and cf.verdict == S.DISAGREE
    assert cf.forward.seeds_confirm == tuple(CONF) and cf.backward.seeds_confirm == tuple(SEL)
    assert cf.p_value == max(cf.forward.p_value, cf.backward.p_value) < 0.05
    assert cf.lead == pytest.approx(np.mean(np.r_[cf.forward.diffs, cf.backward.diffs]))
    agree = S.cross_fit(t, SEL, CONF, reference="ours")
    assert agree.verdict == S.AGREE
    # 5 seeds per half can never be significant: min p = 2/32 > 0.05
    small = S.cross_fit(t, list(range(5)), list(range(5, 10)), reference="paper")
    assert small.same_winner and not small.confirmed and small.verdict == S.WITHIN_NOISE


def test_split_refuses_overlapping_or_missing_seeds():
    t = _table(a=np.zeros(20), b=np.ones(20))
    with pytest.raises(UserError):
        S.split_select_confirm(t, [0, 1, 2], [2, 3, 4])
    with pytest.raises(UserError):
        S.split_select_confirm(t, [0, 1], [30, 31])
    with pytest.raises(UserError):
        S.split_select_confirm({"a": t["a"]}, [0, 1], [2, 3])
    with pytest.raises(UserError):
        S.split_select_confirm(t, [0, 1], [2, 3], reference="zzz")

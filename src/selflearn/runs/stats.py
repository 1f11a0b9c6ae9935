"""Paired statistics for every verdict between two methods or planners.

Two methods evaluated on the same seeds give *paired* samples: seed i's episode of A and seed i's
episode of B share the problem, the start and the noise streams. Every comparison here keeps that
pairing, so shared luck cancels and the interval is the right width:

* ``paired_bootstrap(a, b)``: the difference mean(a - b) with a percentile bootstrap interval over
  seeds (Efron and Tibshirani 1993). ``a`` and ``b`` are ``(seeds,)`` or ``(seeds, budgets)``; with
  budgets the statistic is the average over budgets of the per-budget paired differences, and a
  resample draws whole seeds (all budgets of a seed together), because the budgets share the seeds and
  are not independent. NaN entries (e.g. steps of an episode that failed) are left out per budget.
* ``success_difference``, ``return_difference``: the bootstrap on 0/1 successes and on returns.
* ``steps_difference``: steps compared only on the seeds where *both* succeeded (per budget).
* ``mcnemar_exact``: McNemar's exact test on paired successes: under H0 the discordant seeds (one
  succeeded, the other not) split 50/50, p = min(1, 2 P[Binomial(b + c, 1/2) <= min(b, c)]).
* ``verdict(interval)``: "supported" when the whole interval lies on the claimed side of 0,
  "contradicted" when it lies on the other side, "within noise" whenever it contains 0; with the
  interval text to print beside it. With few seeds a percentile bootstrap is too narrow (3 seeds that
  all moved the same way give a point interval), so every interval also carries the p-value of the
  paired sign-flip randomisation test (Fisher; exact up to 16 seeds, else 10,000 seeded random flips)
  and a side is only taken when that p is below 1 - level too (3 seeds: never, min p = 0.25).

Defaults: 10,000 resamples, 95 % level, resampling seed 0 (so a report regenerates the same numbers).

Power and selection tools (issue 29; Part A's lookup report, ``partA.lookup``, uses ``bca_interval``
with ``expand=True``, ``exact_permutation_p``, ``holm``, ``hedges_gz`` / ``cohens_dz`` and
``min_attainable_p``): ``bca_interval`` (BCa bootstrap,
Efron 1987), ``exact_permutation_p`` and ``min_attainable_p`` (what n seeds can ever show), ``holm``,
``cohens_dz`` / ``hedges_gz``, ``split_select_confirm`` / ``cross_fit`` (choose the winner on some seeds,
score it on others) and ``three_way_verdict`` (agree / disagree / within noise against a paper's pick).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import replace as _replace
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

from selflearn.core.errors import UserError

RESAMPLES = 10_000
LEVEL = 0.95
SEED = 0

SUPPORTED = "supported"
CONTRADICTED = "contradicted"
WITHIN_NOISE = "within noise"


@dataclass(frozen=True)
class Interval:
    """A paired difference A - B: point ``estimate``, ``[low, high]`` at ``level``, over ``n`` seeds."""

    estimate: float
    low: float
    high: float
    level: float
    n: int
    method: str = "paired bootstrap over seeds"
    p_value: float = float("nan")  # paired sign-flip randomisation test of "no difference"

    def contains_zero(self) -> bool:
        return self.low <= 0.0 <= self.high

    def text(self, scale: float = 1.0, unit: str = "", digits: int = 1) -> str:
        """'+12.0 points [95% CI +5.0, +19.0; paired bootstrap over 100 seeds]' (values times ``scale``)."""
        f = lambda x: f"{scale * x:+.{digits}f}" if math.isfinite(x) else "n/a"  # noqa: E731
        u = f" {unit}" if unit else ""
        p = f", sign-flip p = {self.p_value:.2g}" if math.isfinite(self.p_value) else ""
        return (f"{f(self.estimate)}{u} [{100 * self.level:.0f}% CI {f(self.low)}, {f(self.high)}; "
                f"{self.method}, {self.n} seeds{p}]")


class McNemar(NamedTuple):
    """Discordant pairs: ``a_only`` seeds where only A succeeded, ``b_only`` only B; exact two-sided p."""

    a_only: int
    b_only: int
    p_value: float

    def text(self) -> str:
        return f"McNemar exact p = {self.p_value:.3g} ({self.a_only} vs {self.b_only} discordant seeds)"


class Verdict(NamedTuple):
    """``label`` (supported / contradicted / within noise) and the interval ``text`` to print beside it."""

    label: str
    text: str

    def __str__(self) -> str:
        return f"{self.label} ({self.text})"


# ---- the bootstrap --------------------------------------------------------------------------------
def _as_matrix(x, name: str) -> np.ndarray:
    m = np.asarray(x, dtype=float)
    if m.ndim == 1:
        m = m[:, None]
    if m.ndim != 2 or m.shape[0] == 0:
        raise UserError(f"{name} must be a non-empty (seeds,) or (seeds, budgets) array, got shape {np.shape(x)}")
    return m


def _statistic(d: np.ndarray) -> np.ndarray:
    """Mean over budgets of the per-budget mean over valid seeds; ``d`` is (..., seeds, budgets)."""
    valid = ~np.isnan(d)
    count = valid.sum(axis=-2)
    per_budget = np.where(count > 0, np.where(valid, d, 0.0).sum(axis=-2) / np.maximum(count, 1), np.nan)
    ok = ~np.isnan(per_budget)
    k = ok.sum(axis=-1)
    return np.where(k > 0, np.where(ok, per_budget, 0.0).sum(axis=-1) / np.maximum(k, 1), np.nan)


def paired_bootstrap(a, b, *, resamples: int = RESAMPLES, level: float = LEVEL, seed: int = SEED,
                     method: str = "paired bootstrap over seeds") -> Interval:
    """Difference A - B (mean over seeds, then over budgets) with a percentile bootstrap interval.

    ``a``, ``b``: (seeds,) or (seeds, budgets), row i of both from seed i. A resample draws seeds with
    replacement and keeps each drawn seed's whole row. NaN marks an entry to leave out. Fewer than two
    usable seeds give a NaN interval (not measurable).
    """
    A, B = _as_matrix(a, "a"), _as_matrix(b, "b")
    if A.shape != B.shape:
        raise UserError(f"paired samples need the same shape, got {A.shape} and {B.shape}")
    if not 0.0 < level < 1.0:
        raise UserError(f"level must lie in (0, 1), got {level}")
    if resamples < 1:
        raise UserError(f"resamples must be >= 1, got {resamples}")
    d = A - B
    usable = ~np.all(np.isnan(d), axis=1)  # seeds with at least one comparable budget
    d = d[usable]
    n = len(d)
    estimate = float(_statistic(d)) if n else float("nan")
    if n < 2:  # one seed says nothing about the spread: not measurable, never a verdict
        return Interval(estimate, float("nan"), float("nan"), level, n, method)
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    chunk = max(1, 2_000_000 // max(1, d.size))  # keep each (chunk, n, budgets) block small
    for lo in range(0, resamples, chunk):
        hi = min(resamples, lo + chunk)
        idx = rng.integers(n, size=(hi - lo, n))
        stats[lo:hi] = _statistic(d[idx])
    stats = stats[~np.isnan(stats)]
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha]) if len(stats) else (float("nan"), float("nan"))
    return Interval(estimate, float(low), float(high), level, n, method, sign_flip_p(d, resamples, seed))


def sign_flip_p(d: np.ndarray, resamples: int = RESAMPLES, seed: int = SEED) -> float:
    """Two-sided p of the paired randomisation test: under "no difference" each seed's row of
    differences is as likely negated; p = share of sign patterns whose |statistic| >= the observed
    one (all 2^n patterns when n <= 16, else ``resamples`` seeded random ones plus the observed)."""
    d = _as_matrix(d, "d")
    n = len(d)
    observed = abs(float(_statistic(d)))
    if not math.isfinite(observed):
        return float("nan")
    if n <= 16:
        signs = 1.0 - 2.0 * ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1)
    else:
        signs = np.random.default_rng([seed, 1]).choice([-1.0, 1.0], size=(resamples, n))
    chunk = max(1, 2_000_000 // max(1, d.size))
    hits = 0
    for lo in range(0, len(signs), chunk):
        flipped = np.abs(_statistic(d[None] * signs[lo:lo + chunk, :, None]))
        hits += int(np.sum(flipped >= observed - 1e-12))
    if n <= 16:
        return hits / len(signs)
    return (hits + 1) / (len(signs) + 1)


def success_difference(success_a, success_b, **kw) -> Interval:
    """Success-rate difference A - B (a fraction; ``text(scale=100, unit='points')`` prints points)."""
    return paired_bootstrap(np.asarray(success_a, dtype=float), np.asarray(success_b, dtype=float), **kw)


def return_difference(return_a, return_b, **kw) -> Interval:
    """Mean-return difference A - B."""
    return paired_bootstrap(return_a, return_b, **kw)


def steps_difference(steps_a, success_a, steps_b, success_b, **kw) -> Interval:
    """Steps difference A - B on the seeds where both succeeded (per budget; others left out)."""
    sa, sb = _as_matrix(success_a, "success_a").astype(bool), _as_matrix(success_b, "success_b").astype(bool)
    both = sa & sb
    A = np.where(both, _as_matrix(steps_a, "steps_a"), np.nan)
    B = np.where(both, _as_matrix(steps_b, "steps_b"), np.nan)
    kw.setdefault("method", "paired bootstrap over seeds where both succeeded")
    return paired_bootstrap(A, B, **kw)


# ---- McNemar --------------------------------------------------------------------------------------
def _binom_cdf_half(k: int, n: int) -> float:
    """P[Binomial(n, 1/2) <= k], exactly (integer arithmetic)."""
    return sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n


def mcnemar_exact(success_a, success_b) -> McNemar:
    """McNemar's exact (binomial) two-sided test on paired 0/1 outcomes of one budget, shape (seeds,).

    (Pooling budgets would count a seed several times, so it is refused; use the bootstrap for that.)
    """
    sa, sb = np.asarray(success_a, dtype=bool), np.asarray(success_b, dtype=bool)
    sa = sa[:, 0] if sa.ndim == 2 and sa.shape[1] == 1 else sa
    sb = sb[:, 0] if sb.ndim == 2 and sb.shape[1] == 1 else sb
    if sa.ndim != 1 or sa.shape != sb.shape:
        raise UserError(f"McNemar needs two (seeds,) arrays of one budget, got {np.shape(success_a)} and "
                        f"{np.shape(success_b)}")
    b, c = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
    n = b + c
    p = 1.0 if n == 0 else min(1.0, 2.0 * _binom_cdf_half(min(b, c), n))
    return McNemar(b, c, p)


# ---- verdicts -------------------------------------------------------------------------------------
def verdict(interval: Interval, higher_is_better: bool = True, scale: float = 1.0, unit: str = "",
            digits: int = 1) -> Verdict:
    """'supported' if the interval lies wholly on the claimed side of 0, 'contradicted' if wholly on the
    other side, 'within noise' if it contains 0 (or is not measurable, or the sign-flip p is not below
    1 - level); with the interval's text."""
    text = interval.text(scale, unit, digits)
    if not (math.isfinite(interval.low) and math.isfinite(interval.high)):
        return Verdict(WITHIN_NOISE, text + " (not measurable)")
    if interval.contains_zero() or not interval.p_value < 1.0 - interval.level:
        return Verdict(WITHIN_NOISE, text)
    better = interval.low > 0.0 if higher_is_better else interval.high < 0.0
    return Verdict(SUPPORTED if better else CONTRADICTED, text)


def compare_success(success_a, success_b, **kw) -> tuple[Interval, McNemar | None, Verdict]:
    """Claim 'A succeeds more often than B': bootstrap interval in points, McNemar (one budget), verdict."""
    iv = success_difference(success_a, success_b, **kw)
    v = verdict(iv, True, scale=100.0, unit="points")
    if np.ndim(success_a) == 2 and np.shape(success_a)[1] > 1:  # several budgets: the bootstrap alone
        return iv, None, v
    mc = mcnemar_exact(success_a, success_b)
    return iv, mc, Verdict(v.label, f"{v.text}; {mc.text()}")


# ---- power, effect size and out-of-sample selection (issue 29) --------------------------------------
# Everything below is additive: no function above calls it, so every committed report is unchanged.
# Conventions: ``diffs`` is a (seeds,) sequence of paired differences (one number per seed; average a
# seed's budgets first); NaN entries are dropped (a seed that could not be compared). ``rng`` is an int
# seed (default ``SEED``) or a ``numpy.random.Generator``: the same int always gives the same numbers.

AGREE = "agree"
DISAGREE = "disagree"
EXACT_MAX = 20  # exact sign-flip enumeration up to this many seeds (2^19 patterns, ~0.1 s), Monte Carlo above

_NORMAL = NormalDist()


def _diff_vector(diffs, name: str = "diffs") -> np.ndarray:
    d = np.asarray(diffs, dtype=float)
    if d.ndim == 2 and d.shape[1] == 1:
        d = d[:, 0]
    if d.ndim != 1:
        raise UserError(f"{name} must be a (seeds,) array of paired differences, got shape {np.shape(diffs)}")
    return d[~np.isnan(d)]


@functools.lru_cache(maxsize=256)
def _expanded_z(p: float, n: int) -> float:
    """Hesterberg's expansion: z with z * sqrt((n-1)/n) = t_{p, n-1}, i.e. z = sqrt(n/(n-1)) t_{p, n-1}."""
    from scipy.stats import t as _t  # scipy is a dependency; only this optional path needs it

    return float(math.sqrt(n / (n - 1)) * _t.ppf(p, n - 1))


def bca_interval(diffs, confidence: float = LEVEL, resamples: int = RESAMPLES, rng=SEED, *,
                 expand: bool = False) -> Interval:
    """BCa bootstrap interval of the mean of paired differences (Efron 1987, JASA 82:171; Efron and
    Tibshirani 1993, ch. 14.3).

    With theta = mean(d) over the n seeds and theta*_1..B the means of B resamples of the seeds (with
    replacement):

    * bias correction z0 = Phi^-1((#{theta*_b < theta} + #{theta*_b = theta} / 2) / B) (ties counted
      half, so discrete differences such as 0/1 successes do not bias z0 downwards; with no ties this is
      Efron's #{theta* < theta} / B, as in ``scipy.stats.bootstrap(method="BCa")``);
    * acceleration from the jackknife: u_i = theta_(.) - theta_(-i), a = sum u_i^3 / (6 (sum u_i^2)^1.5);
      for the mean u_i = (d_i - mean(d)) / (n - 1), so a = sum (d_i - m)^3 / (6 (sum (d_i - m)^2)^1.5);
    * with z_q = Phi^-1(q) at q = (1 - confidence) / 2 and 1 - q, the levels
      alpha_q = Phi(z0 + (z0 + z_q) / (1 - a (z0 + z_q))), and the interval is the alpha_q quantiles of
      theta*. Where 1 - a (z0 + z_q) <= 0 the level is taken at its limit (0 or 1: min or max of theta*).

    Fallback (documented, ``method`` says so): when all differences are equal the acceleration is 0/0
    and the bootstrap distribution is a point, so the percentile interval ([d, d]) is returned; likewise
    when z0 is infinite (every theta* on one side). Fewer than 2 usable seeds: NaN interval.

    ``expand=True`` applies Hesterberg's small-sample expansion (Hesterberg 2015, "What teachers should
    know about the bootstrap", Am. Stat. 69:371; R package resample, ``CI.bca(expand=TRUE)``): z_q is
    replaced by sqrt(n/(n-1)) t_{q, n-1}, undoing the bootstrap's sqrt((n-1)/n) too-narrow spread and the
    z-for-t substitution. Plain BCa of a mean covers about 90 % at nominal 95 % with 10 normal seeds
    (measured in tests/test_stats_power.py); expanded, about 95 %.

    Returns an ``Interval`` (estimate = mean, p_value NaN: see ``exact_permutation_p``).
    """
    if not 0.0 < confidence < 1.0:
        raise UserError(f"confidence must lie in (0, 1), got {confidence}")
    if resamples < 1:
        raise UserError(f"resamples must be >= 1, got {resamples}")
    d = _diff_vector(diffs)
    n = len(d)
    label = ("expanded " if expand else "") + "BCa bootstrap over seeds"
    estimate = float(d.mean()) if n else float("nan")
    if n < 2:
        return Interval(estimate, float("nan"), float("nan"), confidence, n, label)
    gen = np.random.default_rng(rng)
    theta = np.empty(resamples)
    chunk = max(1, 2_000_000 // n)
    for lo in range(0, resamples, chunk):
        hi = min(resamples, lo + chunk)
        theta[lo:hi] = d[gen.integers(n, size=(hi - lo, n))].mean(axis=1)
    q = (1.0 - confidence) / 2.0
    dev = d - estimate
    ss = float(np.sum(dev ** 2))
    tol = 1e-12 * max(1.0, float(np.max(np.abs(d))))
    below = float(np.sum(theta < estimate - tol)) + 0.5 * float(np.sum(np.abs(theta - estimate) <= tol))
    share = below / resamples
    if ss <= 0.0 or not 0.0 < share < 1.0:  # acceleration 0/0 (all equal) or z0 infinite: percentile
        low, high = np.quantile(theta, [q, 1.0 - q])
        why = "all differences equal" if ss <= 0.0 else "bias correction infinite"
        return Interval(estimate, float(low), float(high), confidence, n,
                        f"percentile bootstrap over seeds (BCa undefined: {why})")
    a = float(np.sum(dev ** 3)) / (6.0 * ss ** 1.5)
    z0 = _NORMAL.inv_cdf(share)
    levels = []
    for p in (q, 1.0 - q):
        z = _expanded_z(p, n) if expand else _NORMAL.inv_cdf(p)
        w = z0 + z
        den = 1.0 - a * w
        levels.append(_NORMAL.cdf(z0 + w / den) if den > 0.0 else (1.0 if w > 0.0 else 0.0))
    low, high = np.quantile(theta, levels)
    return Interval(estimate, float(low), float(high), confidence, n, label)


def exact_permutation_p(diffs, *, resamples: int = RESAMPLES, rng=SEED, exact_max: int = EXACT_MAX) -> float:
    """Two-sided p of the paired sign-flip (permutation) test of "no difference" (Fisher 1935; Good 2005,
    Permutation Tests, ch. 3): under H0 each seed's difference is as likely to have either sign, so with
    T(s) = |sum_i s_i d_i| the p value is p = #{s in {-1, +1}^n : T(s) >= T(1)} / 2^n.

    Exact for n <= ``exact_max`` (20): all 2^n patterns are counted (half of them, since s and -s give the
    same T). Above, Monte Carlo: ``resamples`` patterns drawn with ``rng`` and p = (hits + 1) /
    (resamples + 1), never 0 (Phipson and Smyth 2010). Ties T(s) = T(1) count as hits (relative tolerance
    1e-10). Zero differences are kept (their flips change nothing). No usable seed: NaN.
    """
    d = _diff_vector(diffs)
    n = len(d)
    if n == 0:
        return float("nan")
    observed = abs(float(d.sum()))
    tol = 1e-10 * max(float(np.sum(np.abs(d))), 1e-300)
    if n <= exact_max:
        if n == 1:
            return 1.0
        rest = d[1:]  # fix the first sign to +1: s and -s give the same |sum|
        m = n - 1
        total = 2 ** m
        hits = 0
        chunk = 1 << min(m, 16)
        bits = np.arange(m)
        for lo in range(0, total, chunk):
            codes = np.arange(lo, min(total, lo + chunk))
            signs = 1.0 - 2.0 * ((codes[:, None] >> bits) & 1)
            hits += int(np.sum(np.abs(d[0] + signs @ rest) >= observed - tol))
        return hits / total
    if resamples < 1:
        raise UserError(f"resamples must be >= 1, got {resamples}")
    gen = np.random.default_rng(rng)
    hits = 0
    chunk = max(1, 2_000_000 // n)
    for lo in range(0, resamples, chunk):
        hi = min(resamples, lo + chunk)
        signs = gen.choice(np.array([-1.0, 1.0]), size=(hi - lo, n))
        hits += int(np.sum(np.abs(signs @ d) >= observed - tol))
    return (hits + 1) / (resamples + 1)


def min_attainable_p(n: int) -> float:
    """Smallest two-sided p the exact sign-flip test can give with ``n`` seeds: 2 / 2^n (all differences
    of one sign, no zeros; the pattern and its mirror image are the only two as extreme). 3 seeds: 0.25,
    so no verdict at alpha = 0.05 is reachable; 5 seeds: 0.0625; 6 seeds: 0.03125. Capped at 1."""
    if n < 0:
        raise UserError(f"n must be >= 0, got {n}")
    return min(1.0, 2.0 / 2.0 ** n)


def seeds_needed(alpha: float = 1.0 - LEVEL) -> int:
    """Fewest seeds n with ``min_attainable_p(n) < alpha`` (2 / 2^n < alpha): 6 at alpha = 0.05, 8 at
    0.01. A comparison over fewer seeds can only ever be "within noise"."""
    if not 0.0 < alpha <= 1.0:
        raise UserError(f"alpha must lie in (0, 1], got {alpha}")
    n = 1
    while not min_attainable_p(n) < alpha:
        n += 1
    return n


def holm(pvalues):
    """Holm-Bonferroni adjusted p values (Holm 1979, Scand. J. Statist. 6:65), step-down: with the m p
    values sorted p_(1) <= ... <= p_(m), adj_(i) = max_{j <= i} min(1, (m - j + 1) p_(j)); reject H_(i)
    at family-wise level alpha iff adj_(i) < alpha (or <=, as the caller's rule). Monotone in the sorted
    order, capped at 1, returned in the input order: a list for a sequence, a dict for a mapping. Ties
    keep their input order (the adjusted values of tied p are equal either way)."""
    keys = list(pvalues.keys()) if isinstance(pvalues, Mapping) else None
    vals = [float(v) for v in (pvalues.values() if keys is not None else pvalues)]
    for v in vals:
        if not 0.0 <= v <= 1.0:  # also refuses NaN
            raise UserError(f"p values must lie in [0, 1], got {v}")
    m = len(vals)
    order = sorted(range(m), key=lambda i: vals[i])
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * vals[i]))
        adjusted[i] = running
    return dict(zip(keys, adjusted)) if keys is not None else adjusted


def cohens_dz(diffs) -> float | None:
    """Paired effect size d_z = mean(d) / sd(d), sd with n - 1 (Cohen 1988, Statistical Power Analysis,
    sec. 2.3.5; Lakens 2013, Front. Psychol. 4:863, eq. 6). None when it is undefined: fewer than 2 seeds,
    or sd = 0 and mean = 0 (no difference at all). sd = 0 with mean != 0 (every seed moved by the same
    amount): +inf or -inf, the sign of the mean."""
    d = _diff_vector(diffs)
    if len(d) < 2:
        return None
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    if sd == 0.0:
        return None if mean == 0.0 else math.copysign(math.inf, mean)
    return mean / sd


def hedges_correction(n: int) -> float:
    """Small-sample bias correction of a standardised mean difference with df = n - 1 (Hedges 1981,
    J. Educ. Stat. 6:107): J(df) = Gamma(df/2) / (sqrt(df/2) Gamma((df-1)/2)), about 1 - 3 / (4 df - 1);
    J(9) = 0.914 (10 seeds), J(2) = 0.564 (3 seeds). NaN for n < 3 (undefined)."""
    df = n - 1
    if df < 2:
        return float("nan")
    return math.exp(math.lgamma(df / 2.0) - math.lgamma((df - 1) / 2.0)) / math.sqrt(df / 2.0)


def hedges_gz(diffs) -> float | None:
    """Bias-corrected paired effect size g_z = J(n - 1) * d_z (``hedges_correction``, ``cohens_dz``);
    None where d_z is None or n < 3; +-inf stays +-inf."""
    dz = cohens_dz(diffs)
    n = len(_diff_vector(diffs))
    if dz is None or n < 3:
        return None
    return dz * hedges_correction(n)


def three_way_verdict(diffs, alpha: float = 1.0 - LEVEL, *, ours=None, paper=None, higher_is_better: bool = True,
                      resamples: int = RESAMPLES, rng=SEED, expand: bool = False) -> str:
    """Answer "is the paper's pick worse than ours?" from ``diffs`` = ours - paper's pick per seed
    (confirmation seeds: never the seeds that chose ours).

    * "agree" when ours IS the paper's pick (``ours == paper``, both given; the diffs are then moot);
    * "disagree" when the BCa interval at confidence 1 - alpha (``bca_interval``) lies wholly on the
      side where ours is better (low > 0, or high < 0 when lower is better) AND the exact sign-flip p
      (``exact_permutation_p``, two-sided) is below alpha; both must hold, so with fewer than
      ``seeds_needed(alpha)`` seeds "disagree" is unreachable;
    * "within noise" otherwise, including the case where the paper's pick is clearly *better* than ours
      (then there is no evidence that the paper's pick is worse: our selection did not hold up).
    """
    if ours is not None and paper is not None and ours == paper:
        return AGREE
    if not 0.0 < alpha < 1.0:
        raise UserError(f"alpha must lie in (0, 1), got {alpha}")
    iv = bca_interval(diffs, 1.0 - alpha, resamples, rng, expand=expand)
    if not (math.isfinite(iv.low) and math.isfinite(iv.high)):
        return WITHIN_NOISE
    ours_better = iv.low > 0.0 if higher_is_better else iv.high < 0.0
    if ours_better and exact_permutation_p(diffs, resamples=resamples, rng=rng) < alpha:
        return DISAGREE
    return WITHIN_NOISE


@dataclass(frozen=True, eq=False)
class SelectConfirm:
    """One select-then-confirm split (``split_select_confirm``). ``diffs`` is the winner's lead over the
    runner-up per confirmation seed, oriented so that positive = winner better; ``interval`` its BCa
    interval (p_value = the exact sign-flip p), ``effect_size`` its ``cohens_dz``. ``confirmation_best``
    is the best candidate on the confirmation seeds (reported, never used to choose). With a
    ``reference`` (e.g. the paper's pick): ``reference_diffs`` the winner's lead over it per confirmation
    seed (zeros when the winner is the reference) and ``verdict`` (``three_way_verdict``)."""

    winner: str
    runner_up: str
    selection_means: dict
    confirmation_means: dict
    confirmation_best: str
    seeds_select: tuple
    seeds_confirm: tuple
    diffs: np.ndarray
    interval: Interval
    p_value: float
    effect_size: float | None
    reference: str | None = None
    reference_diffs: np.ndarray | None = None
    verdict: str | None = None


def _ranked(means: dict, sign: float) -> list:
    """Candidates best first (by sign * mean), ties broken by name so the choice is deterministic."""
    return sorted(means, key=lambda c: (-sign * means[c], str(c)))


def split_select_confirm(scores_by_candidate: Mapping, seeds_select: Sequence, seeds_confirm: Sequence,
                         higher_is_better: bool = True, *, reference=None, alpha: float = 1.0 - LEVEL,
                         resamples: int = RESAMPLES, rng=SEED, expand: bool = False) -> SelectConfirm:
    """Choose on some seeds, score on others (the cure for winner's curse: a best-of-k chosen and scored
    on the same seeds has an upward-biased lead; Cawley and Talbot 2010, JMLR 11:2079; the hold-out
    logic of Mosteller and Tukey 1977).

    ``scores_by_candidate[name][seed]`` is one score per candidate and seed. On ``seeds_select`` only: the
    winner W and runner-up R are the best and second-best mean scores (ties by name). On
    ``seeds_confirm`` only (disjoint from the selection seeds, else UserError): the lead
    d_s = sign * (score_W(s) - score_R(s)), sign = +1 if higher is better else -1, its mean with
    ``bca_interval``, ``exact_permutation_p`` and ``cohens_dz``. With ``reference`` the winner is also
    compared with it on the confirmation seeds and ``three_way_verdict`` (ours = W, paper = reference)
    is filled in. Every candidate needs a finite score on every seed of both lists.
    """
    sel, conf = list(seeds_select), list(seeds_confirm)
    if not sel or not conf:
        raise UserError("need at least one selection seed and one confirmation seed")
    if len(set(sel)) != len(sel) or len(set(conf)) != len(conf):
        raise UserError("a seed is listed twice in the selection or the confirmation seeds")
    overlap = set(sel) & set(conf)
    if overlap:
        raise UserError(f"selection and confirmation seeds must be disjoint, both have {sorted(overlap, key=str)}")
    if len(scores_by_candidate) < 2:
        raise UserError(f"need at least two candidates, got {len(scores_by_candidate)}")
    if reference is not None and reference not in scores_by_candidate:
        raise UserError(f"reference {reference!r} is not among the candidates")
    table = {}
    for name, by_seed in scores_by_candidate.items():
        missing = [s for s in sel + conf if s not in by_seed or not math.isfinite(float(by_seed[s]))]
        if missing:
            raise UserError(f"candidate {name!r} has no finite score for seeds {missing}")
        table[name] = by_seed
    sign = 1.0 if higher_is_better else -1.0
    sel_means = {c: float(np.mean([float(table[c][s]) for s in sel])) for c in table}
    conf_means = {c: float(np.mean([float(table[c][s]) for s in conf])) for c in table}
    winner, runner_up = _ranked(sel_means, sign)[:2]

    def lead(other) -> np.ndarray:
        return np.array([sign * (float(table[winner][s]) - float(table[other][s])) for s in conf])

    diffs = lead(runner_up)
    p = exact_permutation_p(diffs, resamples=resamples, rng=rng)
    iv = _replace(bca_interval(diffs, 1.0 - alpha, resamples, rng, expand=expand), p_value=p)
    ref_diffs = verdict_ = None
    if reference is not None:
        ref_diffs = lead(reference)
        verdict_ = three_way_verdict(ref_diffs, alpha, ours=winner, paper=reference, higher_is_better=True,
                                     resamples=resamples, rng=rng, expand=expand)
    return SelectConfirm(winner, runner_up, sel_means, conf_means, _ranked(conf_means, sign)[0], tuple(sel),
                         tuple(conf), diffs, iv, p, cohens_dz(diffs), reference, ref_diffs, verdict_)


@dataclass(frozen=True, eq=False)
class CrossFit:
    """Both directions of a two-half split (``cross_fit``): ``forward`` selects on half A and confirms on
    B, ``backward`` the reverse. ``same_winner``: both directions chose the same candidate (``winner``,
    else None). ``lead``: mean of both confirmation leads (every seed used once, always out of sample for
    its own direction). ``p_value``: max of the two exact p (intersection-union test, Berger 1982: valid
    at level alpha whatever the dependence). ``confirmed``: same winner AND both directions' leads
    significant (interval above 0 and p < alpha). ``verdict``: see ``cross_fit``."""

    forward: SelectConfirm
    backward: SelectConfirm
    same_winner: bool
    winner: str | None
    lead: float
    p_value: float
    confirmed: bool
    verdict: str | None = None


def cross_fit(scores_by_candidate: Mapping, seeds_a: Sequence, seeds_b: Sequence, higher_is_better: bool = True,
              *, reference=None, alpha: float = 1.0 - LEVEL, resamples: int = RESAMPLES, rng=SEED,
              expand: bool = False) -> CrossFit:
    """``split_select_confirm`` both ways (select on A, confirm on B; then select on B, confirm on A) and
    combined conservatively (cross-fitting as in Chernozhukov et al. 2018, Econom. J. 21:C1, with an
    intersection-union combination, Berger 1982, Technometrics 24:295):

    * the winner is reported as confirmed only if it is the same both ways AND each direction's lead
      over its runner-up is significant on its own confirmation half (BCa interval above 0 and exact
      p < alpha); the combined p is max(p_forward, p_backward);
    * with ``reference``: "agree" when the same winner both ways is the reference; "disagree" when the
      same winner both ways is not the reference and both directions' ``three_way_verdict`` say
      "disagree"; "within noise" otherwise (including different winners: the choice itself is noise).

    Each half needs ``seeds_needed(alpha)`` seeds (6 at 0.05, so 12 in all) for any significance.
    """
    kw = dict(reference=reference, alpha=alpha, resamples=resamples, rng=rng, expand=expand)
    fwd = split_select_confirm(scores_by_candidate, seeds_a, seeds_b, higher_is_better, **kw)
    bwd = split_select_confirm(scores_by_candidate, seeds_b, seeds_a, higher_is_better, **kw)
    same = fwd.winner == bwd.winner
    winner = fwd.winner if same else None
    lead = float(np.mean(np.concatenate([fwd.diffs, bwd.diffs])))
    p = max(fwd.p_value, bwd.p_value)

    def significant(r: SelectConfirm) -> bool:
        return math.isfinite(r.interval.low) and r.interval.low > 0.0 and r.p_value < alpha

    confirmed = same and significant(fwd) and significant(bwd)
    verdict_ = None
    if reference is not None:
        if same and winner == reference:
            verdict_ = AGREE
        elif same and fwd.verdict == DISAGREE and bwd.verdict == DISAGREE:
            verdict_ = DISAGREE
        else:
            verdict_ = WITHIN_NOISE
    return CrossFit(fwd, bwd, same, winner, lead, p, confirmed, verdict_)

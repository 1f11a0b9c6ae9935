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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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

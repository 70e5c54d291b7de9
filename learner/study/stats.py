"""Statistics over Monte Carlo trials: the mean and its 95% confidence interval.

The interval is Student's t-interval for the mean of independent trials,

    mean +- t_{1 - alpha/2, n-1} * s / sqrt(n),    s^2 = sum (x - mean)^2 / (n - 1),

which is exact for normally distributed trial outcomes and a good approximation for the
25 trials of the study. It needs n >= 2; with n = 1 the half-width is undefined (NaN),
with n = 0 so is the mean. The t quantile is computed here (no SciPy): the t CDF is a
regularised incomplete beta function, evaluated by its continued fraction (Lentz), and
inverted by bisection.

Curves over iterations are arrays of shape (trials, iterations); NaN marks a trial where
a quantity is undefined at an iteration (for instance failures per high-fidelity sample
before any high-fidelity sample) and is left out of that iteration's statistics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


MIN_TRIALS_FOR_BANDS = 5  # fewer: the t factor is 3.2 (4 trials) to 12.7 (2), bands too wide to read


def few_trials_warning(trials: int, confidence: float = 0.95) -> str | None:
    """What to tell a user whose study has fewer than ``MIN_TRIALS_FOR_BANDS`` trials per point."""
    if trials >= MIN_TRIALS_FOR_BANDS:
        return None
    if trials < 2:
        return (f"{trials} trial per point: no {confidence:.0%} confidence band can be computed "
                f"(at least 2 are needed; {MIN_TRIALS_FOR_BANDS} or more give bands worth reading)")
    factor = t_quantile(1 - (1 - confidence) / 2, trials - 1)
    return (f"{trials} trials per point: the {confidence:.0%} bands are mean +- {factor:.1f} standard errors "
            f"(Student's t): too wide to tell algorithms apart; use {MIN_TRIALS_FOR_BANDS} or more trials for figures")


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom."""
    if df <= 0:
        raise ValueError(f"degrees of freedom must be positive, got {df}")
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The p-quantile of Student's t (bisection on ``t_cdf``, to about 1e-12)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Estimate:
    """A mean over n trials with its confidence interval [low, high]."""

    mean: float
    low: float
    high: float
    n: int

    @property
    def half_width(self) -> float:
        return self.high - self.mean

    def format(self, digits: int = 3) -> str:
        if self.n == 0:
            return "n/a"
        if self.n == 1 or math.isnan(self.low):
            return f"{self.mean:.{digits}g}"
        return f"{self.mean:.{digits}g} [{self.low:.{digits}g}, {self.high:.{digits}g}]"


def mean_ci(values, confidence: float = 0.95) -> Estimate:
    """Mean and t confidence interval of the finite values (NaN entries are left out)."""
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[~np.isnan(x)]
    n = int(x.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    m = float(x.mean())
    if n == 1:
        return Estimate(m, math.nan, math.nan, 1)
    half = t_quantile(0.5 + confidence / 2.0, n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return Estimate(m, m - half, m + half, n)


@dataclass(frozen=True)
class Band:
    """Per-iteration mean and confidence band of a (trials, iterations) array."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: np.ndarray


def band(curves: np.ndarray, confidence: float = 0.95) -> Band:
    """``mean_ci`` of every column of ``curves`` (shape (trials, iterations)), vectorised."""
    x = np.asarray(curves, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"curves must be 2-D (trials, iterations), got shape {x.shape}")
    ok = ~np.isnan(x)
    n = ok.sum(axis=0)
    total = np.where(ok, x, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        sq = np.where(ok, (x - mean) ** 2, 0.0).sum(axis=0)
        sd = np.sqrt(sq / (n - 1))
        t = np.array([t_quantile(0.5 + confidence / 2.0, k - 1) if k >= 2 else np.nan for k in range(int(n.max(initial=0)) + 1)])
        half = np.where(n >= 2, t[n] * sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return Band(mean=mean, low=mean - half, high=mean + half, n=n)


def ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """Element-wise numerator / denominator, NaN where the denominator is 0 (undefined)."""
    num = np.asarray(numerator, dtype=float)
    den = np.asarray(denominator, dtype=float)
    out = np.full(np.broadcast(num, den).shape, np.nan)
    np.divide(num, den, out=out, where=den != 0)
    return out

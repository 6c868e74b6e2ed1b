"""Chi-square quantiles without scipy (for innovation gates and NEES/NIS bounds)."""

from __future__ import annotations

import math


def chi2_cdf(x: float, df: int) -> float:
    """P(X <= x) for X ~ chi-square(df): the regularized lower incomplete gamma P(df/2, x/2)."""
    if x <= 0.0:
        return 0.0
    a = 0.5 * df
    h = 0.5 * x
    if df == 2:
        return -math.expm1(-h)
    # Series P(a, h) = e^-h h^a / Gamma(a+1) * sum h^n / ((a+1)...(a+n)); converges for any h.
    term = 1.0
    total = 1.0
    n = 0
    while term > 1e-17 * total and n < 100_000:
        n += 1
        term *= h / (a + n)
        total += term
    return min(1.0, math.exp(-h + a * math.log(h) - math.lgamma(a + 1.0) + math.log(total)))


def chi2_ppf(probability: float, df: int) -> float:
    """The ``probability`` quantile of chi-square(df), by bisection on :func:`chi2_cdf`."""
    if not 0.0 < probability < 1.0:
        raise ValueError("probability must be in (0, 1)")
    if df < 1:
        raise ValueError("df must be >= 1")
    if df == 2:
        return -2.0 * math.log1p(-probability)
    lo, hi = 0.0, max(10.0, 4.0 * df)
    while chi2_cdf(hi, df) < probability:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, df) < probability:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * hi:
            break
    return 0.5 * (lo + hi)

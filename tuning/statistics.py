"""Exact and distribution-free confidence bounds of the statistics a run reports."""

from __future__ import annotations

import numpy as np
from jax.scipy.special import betainc


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """Exact one-sided upper confidence bound on a binomial rate after k events in n trials: the p with
    P(X <= k | n, p) = 1 - confidence, i.e. the ``confidence`` quantile of Beta(k + 1, n - k) (1 if k = n)."""
    if k >= n:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(60):           # bisection on the regularised incomplete beta function
        mid = (lo + hi) / 2
        if float(betainc(k + 1.0, float(n - k), mid)) < confidence:
            lo = mid
        else:
            hi = mid
    return hi


def median_interval(differences, confidence: float = 0.95) -> tuple[float, float]:
    """A distribution-free interval of the median of ``differences`` (the paired differences of two candidates):
    the order statistics d_(k) and d_(n + 1 - k) of the sign test, k the largest rank with
    P(Bin(n, 1/2) <= k - 1) <= (1 - confidence) / 2, so that the interval covers the median with probability at
    least ``confidence`` whatever the distribution (heavy tails included). NaN values are left out; (nan, nan)
    when fewer are left than the confidence needs (n = 5 at 95 %)."""
    d = np.sort(np.asarray(differences, dtype=float))
    d = d[~np.isnan(d)]
    n, alpha = d.size, (1 - confidence) / 2

    def below(j: int) -> float:     # P(Bin(n, 1/2) <= j) = I_{1/2}(n - j, j + 1)
        return 1.0 if j >= n else float(betainc(float(n - j), j + 1.0, 0.5))

    if n == 0 or below(0) > alpha:
        return float("nan"), float("nan")
    lo, hi = 0, n // 2          # below(lo) <= alpha < below(hi + 1) after the search: k - 1 = lo
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if below(mid) <= alpha:
            lo = mid
        else:
            hi = mid - 1
    k = lo + 1
    return float(d[k - 1]), float(d[n - k])

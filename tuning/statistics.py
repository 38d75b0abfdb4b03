"""Exact confidence bounds of the statistics a run reports."""

from __future__ import annotations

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

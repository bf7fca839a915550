"""Small statistics used by the sweep, evaluation and benchmark scripts: the Wilson interval of a success rate and
the two-proportion z-test between two of them, and McNemar's exact test when they were measured on the same scenes."""

from __future__ import annotations

import math

__all__ = ["mcnemar_exact", "two_proportion_test", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate (``z`` = 1.96)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def two_proportion_test(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """The pooled two-proportion z-test of H0: p1 = p2, from ``k1`` successes in ``n1`` trials and ``k2`` in
    ``n2``: ``(z, p)`` with z = (p1 - p2) / sqrt(p (1 - p) (1/n1 + 1/n2)), p the pooled rate, and the two-sided
    p-value 2 (1 - Phi(|z|)) = erfc(|z| / sqrt 2). Equal rates of 0 or 1 give (0, 1)."""
    for name, k, n in (("first", k1, n1), ("second", k2, n2)):
        if n < 1 or not 0 <= k <= n:
            raise ValueError(f"two_proportion_test: the {name} sample needs n >= 1 and 0 <= k <= n, got k={k}, n={n}")
    pooled = (k1 + k2) / (n1 + n2)
    var = pooled * (1 - pooled) * (1 / n1 + 1 / n2)
    if var == 0:  # both all successes or all failures: the rates are equal
        return (0.0, 1.0)
    z = (k1 / n1 - k2 / n2) / math.sqrt(var)
    return (z, math.erfc(abs(z) / math.sqrt(2)))


def mcnemar_exact(wins: int, losses: int) -> float:
    """McNemar's exact test of two policies on the same scenes: ``wins`` scenes only the first succeeded on,
    ``losses`` only the second; the two-sided p-value of H0 "a discordant scene is equally likely either way",
    2 P(X <= min(wins, losses)) for X ~ Binomial(wins + losses, 1/2), capped at 1 (1 with no discordant scene)."""
    if wins < 0 or losses < 0:
        raise ValueError(f"mcnemar_exact: counts must be >= 0, got {wins}, {losses}")
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(wins, losses) + 1)) / 2**n
    return min(1.0, 2.0 * tail)

"""Binomial statistics shared by every layer (rollout results, metrics, experiment reports):
Wilson intervals for one arm; McNemar's exact test, a paired bootstrap and the minimum
detectable difference for two arms rolled out on the same episode seeds.

Kept dependency-free (stdlib only) so a rollout worker that records results does not import
torchmetrics, and so the guidance layer's reports use the same interval as the evaluation layer.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from statistics import NormalDist

# z for a two-sided 95% interval.
Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion.

    Unlike the normal approximation it stays inside [0, 1] and is informative at 0/n and n/n,
    which is common for success rates over 20-50 episodes.

    Returns:
        (low, high); (0.0, 1.0) when n == 0 (no episodes: every rate is possible).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    return max(0.0, center - half), min(1.0, center + half)


# ---------------------------------------------------------------------------------------------- paired
def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: binomial test of b successes in b + c trials at 1/2.

    b, c: the discordant pairs (A succeeded where B failed, and the reverse). Concordant pairs
    carry no information about A − B. Equals `scipy.stats.binomtest(b, b + c, 0.5).pvalue`
    (for p = 1/2 the binomial is symmetric, so the two-sided p is twice the smaller tail).
    Returns 1.0 when there is no discordant pair.
    """
    if b < 0 or c < 0:
        raise ValueError(f"mcnemar_exact needs b, c >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def paired_bootstrap(clusters: Sequence[Sequence[float]], n_boot: int = 10_000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float, float]:
    """Mean paired difference and its percentile bootstrap interval, resampling clusters.

    clusters: one list per episode seed with the differences A − B (each in {-1, 0, 1}) of that
        episode seed's pairs, one per training seed. Resampling whole episode seeds keeps the
        pairs that share an episode seed (the same initial state) together, so pooling training
        seeds does not count correlated pairs as independent.
    Returns:
        (mean difference over all pairs, low, high); nan for no pairs.
    """
    clusters = [list(c) for c in clusters if len(c)]
    if not clusters:
        return math.nan, math.nan, math.nan
    sums = [float(sum(c)) for c in clusters]
    counts = [len(c) for c in clusters]
    est = sum(sums) / sum(counts)
    rng = random.Random(seed)
    k = len(clusters)
    stats = []
    for _ in range(n_boot):
        idx = rng.choices(range(k), k=k)
        stats.append(sum(sums[i] for i in idx) / sum(counts[i] for i in idx))
    stats.sort()
    alpha = (1.0 - level) / 2.0
    lo = stats[min(n_boot - 1, max(0, int(math.floor(alpha * n_boot))))]
    hi = stats[min(n_boot - 1, max(0, int(math.ceil((1.0 - alpha) * n_boot)) - 1))]
    return est, lo, hi


def mcnemar_mdd(n: int, discordance: float, alpha: float = 0.05, power: float = 0.8,
                method: str = "exact") -> float:
    """Minimum detectable difference |p_A − p_B| of a paired design with n pairs.

    ψ = the discordance rate (b + c) / n. method "exact": the smallest δ at which the exact
    McNemar test (:func:`mcnemar_power`, p10 = (ψ + δ)/2, p01 = (ψ − δ)/2) reaches `power`;
    "connor": Connor's (1987) normal approximation `n = (z_{1-α/2} √ψ + z_{power} √(ψ − δ²))² / δ²`
    solved for δ (the exact test is conservative, so it needs a few points more). A difference
    can be at most ψ (every discordant pair one way): a design that cannot reach the power even
    then, or ψ = 0, or n = 0, gives nan.
    """
    if not 0.0 <= discordance <= 1.0:
        raise ValueError(f"discordance must lie in [0, 1], got {discordance}")
    if method not in ("exact", "connor"):
        raise ValueError(f"method must be 'exact' or 'connor', got {method!r}")
    if n <= 0 or discordance == 0.0:
        return math.nan
    psi = discordance
    if method == "connor":
        nd = NormalDist()
        za, zb = nd.inv_cdf(1.0 - alpha / 2.0), nd.inv_cdf(power)

        def short(d: float) -> bool:  # True while d is below the MDD
            return d * math.sqrt(n) - za * math.sqrt(psi) - zb * math.sqrt(max(0.0, psi - d * d)) < 0.0
        iterations = 60
    else:
        def short(d: float) -> bool:
            return mcnemar_power(n, (psi + d) / 2.0, (psi - d) / 2.0, alpha) < power
        iterations = 24  # ψ / 2^24: far below a percentage point, 24 exact power sums
    if short(psi):
        return math.nan
    lo, hi = 0.0, psi
    for _ in range(iterations):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if short(mid) else (lo, mid)
    return hi


def mcnemar_power(n: int, p10: float, p01: float, alpha: float = 0.05) -> float:
    """Exact power of the two-sided exact McNemar test with n pairs.

    p10, p01: probabilities of the two discordant outcomes per pair. The number of discordant
    pairs D is Binomial(n, p10 + p01); given D, b is Binomial(D, p10 / (p10 + p01)) and the
    test rejects when `mcnemar_exact(b, D - b) <= alpha`. Used to check :func:`mcnemar_mdd`.
    """
    psi = p10 + p01
    if psi <= 0.0:
        return 0.0
    q = p10 / psi
    total = 0.0
    for d in range(1, n + 1):
        pd = _binom_pmf(d, n, psi)
        if pd < 1e-15:
            continue
        # rejection region b <= k or b >= d - k: the largest k whose two-sided p is <= alpha
        k, tail = -1, 0.0
        for i in range(d // 2 + 1):
            tail += math.exp(_log_comb(d, i) - d * math.log(2.0))
            if 2.0 * tail > alpha:
                break
            k = i
        if k >= 0:
            total += pd * sum(_binom_pmf(b, d, q) + _binom_pmf(d - b, d, q) for b in range(k + 1))
    return total


def _log_comb(n: int, k: int) -> float:
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)


def _binom_pmf(k: int, n: int, p: float) -> float:
    if p <= 0.0:
        return 1.0 if k == 0 else 0.0
    if p >= 1.0:
        return 1.0 if k == n else 0.0
    return math.exp(_log_comb(n, k) + k * math.log(p) + (n - k) * math.log1p(-p))

"""Binomial statistics shared by every layer (rollout results, metrics, experiment reports):
Wilson intervals for one arm; McNemar's exact test, a paired bootstrap and the minimum
detectable difference for two arms rolled out on the same episode seeds.

The tests and intervals are scipy's (imported lazily: a rollout worker that records results
pays for scipy only when it summarises); Holm's adjustment, the across-seed test wrapper and the
cluster bootstrap over episode seeds are ours (scipy's `bootstrap` resamples observations, not
clusters). One module, so every layer's reports use the same interval.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from statistics import NormalDist

# z for a two-sided 95% interval.
Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (`scipy.stats.binomtest(...).proportion_ci`).

    Unlike the normal approximation it stays inside [0, 1] and is informative at 0/n and n/n,
    which is common for success rates over 20-50 episodes.

    Returns:
        (low, high); (0.0, 1.0) when n == 0 (no episodes: every rate is possible).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    level = 2.0 * NormalDist().cdf(z) - 1.0
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return max(0.0, float(ci.low)), min(1.0, float(ci.high))


# ---------------------------------------------------------------------------------------------- paired
def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: `scipy.stats.binomtest(b, b + c, 0.5).pvalue`.

    b, c: the discordant pairs (A succeeded where B failed, and the reverse). Concordant pairs
    carry no information about A − B. Returns 1.0 when there is no discordant pair.
    """
    if b < 0 or c < 0:
        raise ValueError(f"mcnemar_exact needs b, c >= 0, got b={b}, c={c}")
    if b + c == 0:
        return 1.0
    from scipy.stats import binomtest

    return min(1.0, float(binomtest(int(b), int(b + c), 0.5).pvalue))


def holm_adjust(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error control), in the input order.

    scipy has Benjamini-Hochberg (`false_discovery_control`) but not Holm: the k-th smallest p
    becomes max over j <= k of (m - j + 1) p_(j), capped at 1; nan stays nan and is not counted.
    """
    idx = [i for i, p in enumerate(p_values) if not math.isnan(p)]
    order = sorted(idx, key=lambda i: p_values[i])
    m = len(order)
    out = [math.nan] * len(p_values)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        out[i] = running
    return out


def across_seeds_test(differences: Sequence[float]) -> dict[str, float]:
    """Do the per-training-seed differences A − B differ from 0? A one-sample t-test across seeds
    (`scipy.stats.ttest_1samp`): training seeds are the units, so between-seed variance counts,
    which the pooled McNemar test ignores. nan p with fewer than 2 seeds or no spread."""
    d = [float(x) for x in differences if not math.isnan(x)]
    mean = sum(d) / len(d) if d else math.nan
    if len(d) < 2 or max(d) == min(d):
        return {"seeds": len(d), "mean": mean, "t": math.nan, "p": math.nan}
    from scipy.stats import ttest_1samp

    res = ttest_1samp(d, 0.0)
    return {"seeds": len(d), "mean": mean, "t": float(res.statistic), "p": float(res.pvalue)}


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
    import numpy as np
    from scipy.stats import binom

    psi = p10 + p01
    if psi <= 0.0:
        return 0.0
    q = p10 / psi
    total = 0.0
    for d, pd in enumerate(binom.pmf(np.arange(n + 1), n, min(psi, 1.0))):
        if d == 0 or pd < 1e-15:
            continue
        # rejection region b <= k or b >= d - k: the largest k whose two-sided p is <= alpha
        tails = 2.0 * binom.cdf(np.arange(d // 2 + 1), d, 0.5)
        ok = np.nonzero(tails <= alpha)[0]
        if ok.size:
            k = int(ok[-1])
            total += pd * float(binom.cdf(k, d, q) + binom.sf(d - k - 1, d, q))
    return total

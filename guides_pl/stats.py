"""Binomial statistics shared by every layer (rollout results, metrics, experiment reports).

Kept dependency-free (stdlib only) so a rollout worker that records results does not import
torchmetrics, and so the guidance layer's reports use the same interval as the evaluation layer.
"""

from __future__ import annotations

import math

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

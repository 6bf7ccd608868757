"""Selection apart from testing: the episode-seed ranges, and the rule that says a base converged.

Every choice an experiment makes (the base's epoch E, which checkpoint, τ, ψ's rate, any tuning)
is made on **selection** episodes; the table is measured on **test** episodes that no choice has
seen. The two ranges are disjoint by construction and named here once, so a command that picks
something (`benchmarks/convergence.py`) can refuse test seeds, and an experiment can refuse a
rollout seed range that overlaps the selection range.

The convergence rule (issue 30, item 4): a base is converged at its last checkpoint when

* its validation loss moved by less than `max_rel_change` (1%) over the last 20% of its epochs,
  relative to the loss at the start of that stretch, and
* its success on the selection episodes is flat over that stretch: the paired exact McNemar test
  between the two checkpoints, on the same selection seeds, does not reject at α = 0.05.

What makes a base mid-range is what it is given (demos, observations), never when it stops.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from guides_pl.stats import mcnemar_exact

#: selection episodes: convergence curves, τ, checkpoints, rates (2000, 2001, ...)
SELECTION_SEED = 2000
#: test episodes of the headline tables (7000, 7001, ...): used by no selection command
TEST_SEED = 7000
#: the width of each range (a run uses seed, seed + 1, ..., seed + n_episodes - 1)
RANGE = 1000


def seed_range(seed: int, n_episodes: int) -> range:
    return range(int(seed), int(seed) + int(n_episodes))


def in_test_range(seed: int, n_episodes: int) -> bool:
    """Whether episodes `seed` ... `seed + n_episodes - 1` touch the test range."""
    r = seed_range(seed, n_episodes)
    return bool(r) and r.start < TEST_SEED + RANGE and r.stop > TEST_SEED


def in_selection_range(seed: int, n_episodes: int) -> bool:
    r = seed_range(seed, n_episodes)
    return bool(r) and r.start < SELECTION_SEED + RANGE and r.stop > SELECTION_SEED


def _overlap(seed: int | None, n_episodes: int | None, reaches: Any, why: str) -> str | None:
    """`why` prefixed with the episode span when episodes `seed`... reach a range (`reaches`), else None."""
    if seed is None or not n_episodes or not reaches(int(seed), int(n_episodes)):
        return None
    return f"episodes {seed}-{int(seed) + int(n_episodes) - 1} reach {why}"


def selection_overlap(seed: int | None, n_episodes: int | None) -> str | None:
    """Why a table's rollout seeds may not be these (they reach the selection range), or None."""
    return _overlap(seed, n_episodes, in_selection_range,
                    f"the selection range ({SELECTION_SEED}+), where E, tau and checkpoints are chosen; report on "
                    f"other seeds (the headline's test range: {TEST_SEED}+)")


def reaches_test_range(seed: int | None, n_episodes: int | None) -> str | None:
    """Why a selection run (`purpose: selection`) may not use these episodes (they reach the test
    range, which no choice may see), or None."""
    return _overlap(seed, n_episodes, in_test_range,
                    f"the test range ({TEST_SEED}+) of the reported tables; a selection run chooses on the "
                    f"selection range ({SELECTION_SEED}+)")


def convergence_verdict(points: Sequence[Mapping[str, Any]], tail: float = 0.2, max_rel_change: float = 0.01,
                        alpha: float = 0.05) -> dict[str, Any]:
    """Apply the rule of the module docstring to a convergence curve.

    Args:
        points: checkpoints in schedule order, each with `epochs_trained`, `val_loss` (float or
            None) and `outcomes` ({episode seed: 0/1} on the selection episodes).
        tail: the last fraction of the schedule the rule looks at.

    Returns:
        {"converged": bool | None, "from_epoch", "to_epoch", "val_rel_change", "success_from",
        "success_to", "mcnemar_p", "reason"}; converged is None when the curve cannot say (fewer
        than two checkpoints, no validation loss, no common episodes).
    """
    pts = sorted(points, key=lambda p: int(p["epochs_trained"]))
    out: dict[str, Any] = {"converged": None, "tail": tail, "max_rel_change": max_rel_change, "alpha": alpha}
    if len(pts) < 2:
        return {**out, "reason": "fewer than two checkpoints"}
    last = pts[-1]
    start_epoch = int(last["epochs_trained"]) * (1.0 - tail)
    # the checkpoint nearest the start of the tail, other than the last one
    first = min(pts[:-1], key=lambda p: abs(int(p["epochs_trained"]) - start_epoch))
    out.update(from_epoch=int(first["epochs_trained"]), to_epoch=int(last["epochs_trained"]))
    l0, l1 = first.get("val_loss"), last.get("val_loss")
    if l0 is None or l1 is None or l0 == 0:
        return {**out, "reason": "no validation loss at both checkpoints"}
    rel = abs(float(l1) - float(l0)) / abs(float(l0))
    a = {str(k): bool(v) for k, v in (first.get("outcomes") or {}).items()}
    b = {str(k): bool(v) for k, v in (last.get("outcomes") or {}).items()}
    keys = sorted(set(a) & set(b))
    if not keys:
        return {**out, "val_rel_change": rel, "reason": "no common selection episodes"}
    only_first = sum(a[k] and not b[k] for k in keys)
    only_last = sum(b[k] and not a[k] for k in keys)
    p = mcnemar_exact(only_first, only_last)
    loss_ok, flat = rel < max_rel_change, p >= alpha
    reasons = []
    if not loss_ok:
        reasons.append(f"validation loss moved {100 * rel:.1f}% (limit {100 * max_rel_change:.0f}%)")
    if not flat:
        reasons.append(f"success changed (McNemar p = {p:.3f} < {alpha})")
    return {**out, "converged": loss_ok and flat, "val_rel_change": rel,
            "success_from": sum(a[k] for k in keys) / len(keys), "success_to": sum(b[k] for k in keys) / len(keys),
            "episodes": len(keys), "mcnemar_p": p, "reason": "; ".join(reasons) or "both criteria met"}


def format_verdict(v: Mapping[str, Any]) -> str:
    """One line for a report."""
    if v.get("converged") is None:
        return f"Converged: cannot say ({v.get('reason')})."
    rel = v.get("val_rel_change", math.nan)
    return (f"Converged: {'yes' if v['converged'] else 'no'} — epochs {v['from_epoch']} → {v['to_epoch']}: validation "
            f"loss {100 * rel:+.1f}% (|change| < {100 * v['max_rel_change']:.0f}% required), success "
            f"{100 * v['success_from']:.0f}% → {100 * v['success_to']:.0f}% on {v['episodes']} selection episodes "
            f"(McNemar p = {v['mcnemar_p']:.3f}; flat if ≥ {v['alpha']}). {v['reason'].capitalize()}.")

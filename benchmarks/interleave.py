"""Interleaved timing of two loops: short timed blocks of each, alternating, summarised by pairs.

Timing one loop and then the other lets a load change between the two measurements bias their
ratio (on a shared 2-core machine it swung by 1000x either way). Alternating short blocks makes
both loops meet the same load. The order is ABBA ABBA ... (`schedule`): pair j is the j-th block
of each side, always adjacent, and a load that drifts steadily favours neither side on average.

A block record is a dict: `side`, `steps`, `samples` (what its batches held), `start` (a
`time.perf_counter()` reading) and `seconds`.
"""

from __future__ import annotations

import statistics
from typing import Any

OURS, PEER = "ours", "robomimic"


def schedule(pairs: int) -> list[str]:
    """The order of the 2 * `pairs` timed blocks: ours, peer, peer, ours, ours, peer, ..."""
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs}")
    return [s for j in range(pairs) for s in ((OURS, PEER) if j % 2 == 0 else (PEER, OURS))]


def check_alternation(blocks: list[dict[str, Any]], pairs: int) -> None:
    """Raise unless `blocks` ran in `schedule(pairs)`'s order, one after the other without
    overlapping (a block timed while the other side ran would be no pair at all)."""
    sides = [b["side"] for b in blocks]
    if sides != schedule(pairs):
        raise AssertionError(f"timed blocks ran as {sides}, not as {schedule(pairs)}")
    for a, b in zip(blocks, blocks[1:], strict=False):
        if b["start"] < a["start"] + a["seconds"]:
            raise AssertionError(f"a {b['side']} block started before the {a['side']} block before it ended")


def samples_per_s(block: dict[str, Any]) -> float:
    return block["samples"] / block["seconds"]


def summarize(blocks: list[dict[str, Any]]) -> dict[str, Any]:
    """Median samples/s of each side's blocks, the ratio of the medians (ours / peer) and the
    ratio within each pair (j-th block of each side) with its min and max."""
    ours = [samples_per_s(b) for b in blocks if b["side"] == OURS]
    peer = [samples_per_s(b) for b in blocks if b["side"] == PEER]
    if not ours or len(ours) != len(peer):
        raise ValueError(f"{len(ours)} blocks of ours and {len(peer)} of the peer: no pairs")
    pair_ratios = [o / p for o, p in zip(ours, peer, strict=True)]
    med_ours, med_peer = statistics.median(ours), statistics.median(peer)
    return {"ours": med_ours, "peer": med_peer, "ratio": med_ours / med_peer, "pair_ratios": pair_ratios,
            "ratio_min": min(pair_ratios), "ratio_max": max(pair_ratios), "ours_blocks": ours, "peer_blocks": peer}

"""`RESULT {json}` lines: how each benchmark hands its figure to `run_all.py`'s table."""

from __future__ import annotations

import json


def report(figure: str, ours: str, peer: str, ratio: float, goal: str) -> None:
    """One machine-readable result line, collected by `run_all.py` into its table."""
    print("RESULT " + json.dumps({"figure": figure, "ours": ours, "peer": peer, "ratio": round(ratio, 3),
                                  "goal": goal}), flush=True)

"""The paper's ablations as experiment arms (issue 7, item 6).

Each ablation is a named patch of an arm: an experiment arm `{name: ..., ablation: NAME}` gets
these fields unless it sets them itself. "guides" below is the reference GUIDES arm whose
checkpoint the inference-only ablations reuse (`reference` changes it).

* random_guidance: the GUIDES checkpoint, but every Instructor query is answered by a random
  training label (g carries no information about the scene).
* no_task: ψ_η without the task description (no cross-attention), trained like GUIDES.
* zero_shot_instructor: the GUIDES checkpoint driven by the Instructor VLM without the motion
  fine-tune (the untrained base VLM).
* oracle: the GUIDES checkpoint driven by the expert's kinematic labels retrieved for the true
  state, queried every step (the upper bound of what better instructions can give).
"""

from __future__ import annotations

import copy
from typing import Any

ABLATIONS: dict[str, dict[str, Any]] = {
    "random_guidance": {
        "description": "GUIDES weights; random training label at every query",
        "train_from": "{reference}", "rollout": {"source": "random"},
    },
    "no_task": {
        "description": "AEM without the task description (no cross-attention)",
        "finetune": {"aem": {"use_task": False}},
    },
    "zero_shot_instructor": {
        "description": "GUIDES weights; Instructor without motion fine-tune",
        "train_from": "{reference}", "rollout": {"source": "instructor", "instructor": {"zero_shot": True}},
    },
    "oracle": {  # the demo-label oracle (source "demo_oracle"; "expert_oracle" is the look-ahead one)
        "description": "GUIDES weights; expert kinematic labels for the true state, every step",
        "train_from": "{reference}", "rollout": {"source": "demo_oracle", "tau_sim": 1.0},
    },
}


def apply_ablation(arm: dict[str, Any], reference: str = "guides") -> dict[str, Any]:
    """`arm` with its `ablation` expanded (fields the arm sets itself win; dicts merge)."""
    name = arm.get("ablation")
    if name is None:
        return dict(arm)
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r}; known: {sorted(ABLATIONS)}")
    patch = copy.deepcopy(ABLATIONS[name])
    if patch.get("train_from") == "{reference}":
        patch["train_from"] = arm.get("reference", reference)
    own = {k: v for k, v in arm.items() if k not in ("ablation", "reference")}
    out = merged(patch, own)
    out.setdefault("description", "")
    return out


def merged(base: dict[str, Any], over: dict[str, Any] | None) -> dict[str, Any]:
    """`over` on `base` as the config parser composes files (mappings key by key, anything else
    replaced): an ablation's patch under an arm, an arm's `finetune` / `rollout` on the shared
    ones. The project's one deep merge."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out

"""Training on the Instructor's own instructions (`instruction_source: instructor`).

At `setup`, every frame the data module loaded is shown to the trained Instructor (its camera
image and robot state, as at rollout time) and the Instructor's Condition / Next Action replace
the stored labels in the data module's in-memory frame store; nothing is written to disk. With
a CLIP gate configured, consecutive frames with s_t > τ_sim reuse the previous answer, exactly as
a rollout would; without one every frame is queried (batched).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import h5py
import numpy as np

from guides_pl.data import schema
from guides_pl.guidance.gate import DEFAULT_TAU_SIM, ClipImageFeatures, SimilarityGate
from guides_pl.guidance.instructions import load_instructor

log = logging.getLogger(__name__)


def relabel_with_instructor(dm: Any, options: Mapping[str, Any], field: str = schema.KEY_NEXT_ACTION,
                            batch_size: int = 16) -> dict[str, float]:
    """Replace `dm.train_dataset.store.{condition, next_action}` by the Instructor's answers.

    Args:
        dm: a set-up `RobomimicDataModule`.
        options: {"checkpoint" | "zero_shot", "camera" (default "agentview"), "tau_sim",
            "clip_model", "every" (query at most every k-th frame, holding the answer between;
            default 1)} (see :func:`guides_pl.guidance.instructions.load_instructor`).

    Returns:
        {"frames", "queries", "query_rate"}.
    """
    store = getattr(getattr(dm, "train_dataset", None), "store", None)
    if store is None:
        raise RuntimeError("relabel_with_instructor: the data module is not set up (no train_dataset.store)")
    camera = options.get("camera", "agentview")
    image_key = f"{camera}{schema.IMAGE_SUFFIX}" if camera else None
    instructor = load_instructor(options)
    clip = options.get("clip_model")
    gate = SimilarityGate(float(options.get("tau_sim", DEFAULT_TAU_SIM)), ClipImageFeatures(clip), "clip") if clip else None
    n_total = int(store.offsets[-1])
    cond = np.empty(n_total, dtype=object)
    nxt = np.empty(n_total, dtype=object)
    queries = 0
    for d, (file_id, demo) in enumerate(zip(store.demo_file, store.demo_name, strict=True)):
        path = dm.paths[int(file_id)]
        task = dm.task_descriptions[int(file_id)]
        with h5py.File(path, "r") as f:
            obs = f[schema.DATA_GROUP][demo][schema.KEY_OBS]
            if image_key is not None and image_key not in obs:
                raise KeyError(f"{path}: demo {demo} has no 'obs/{image_key}' for the Instructor (collect with --cameras {camera})")
            images = obs[image_key][()] if image_key else None
            states = {k: obs[k][()] for k in (schema.EEF_POS, schema.GRIPPER_QPOS)}
        n = len(states[schema.EEF_POS])
        every = max(1, int(options.get("every", 1)))
        if gate is not None:
            gate.reset()
            ask = [gate.step(gate.features(images[t])) and t % every == 0 for t in range(n)]
        else:
            ask = [t % every == 0 for t in range(n)]
        ask[0] = True
        idx = [t for t in range(n) if ask[t]]
        outs = instructor.generate(
            [images[t] if images is not None else None for t in idx],
            [{k: v[t] for k, v in states.items()} for t in idx],
            [task] * len(idx), batch_size=batch_size,
        )
        queries += len(idx)
        by_t = dict(zip(idx, outs, strict=True))
        start = int(store.offsets[d])
        last = None
        for t in range(n):
            last = by_t.get(t, last)
            cond[start + t] = last.condition or last.raw
            nxt[start + t] = last.next_action or last.raw
    store.condition, store.next_action = cond, nxt
    stats = {"frames": float(n_total), "queries": float(queries), "query_rate": queries / max(n_total, 1)}
    log.info("Instructor relabeled %d frames with %d queries (%s)", n_total, queries, field)
    return stats

"""Training on the Instructor's own instructions (`instruction_source: instructor | mixed`).

At `setup`, every demo the data module loaded is replayed through the rollout's query protocol
(`guides_pl.guidance.rollout_policy.GuidedRolloutPolicy`): the policy plans every
`n_action_steps` frames (1 for the BC-Transformer, the chunk length for Diffusion Policy); at each
planning frame the similarity gate built by the same `build_gate` as at rollout (φ features of the
observation history padded at the start by repeating the first frame, or CLIP features of the
gate camera; `tau_sim`, `gate_reference`) decides whether the Instructor is asked (its camera
image and robot state, as `InstructorSource` sends them); between queries the last answer holds.

The answers are cached in the HDF5 beside the labels, `data/<demo>/instructor_labels/<key>/
{condition, next_action, queried}`, where `key` hashes the Instructor checkpoint's content (every
file of its folder or archive) and the gate settings (plus φ's weights when φ is the gate's
feature): a rerun with the same Instructor and gate reads them back, another Instructor (or gate)
recomputes and adds its own group. A file is written by copying it, writing the copy and renaming
it over the original, so a reader never sees a half-written cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from guides_pl.atomic import atomic_edit
from guides_pl.data import schema
from guides_pl.guidance.gate import DEFAULT_TAU_SIM, build_gate
from guides_pl.guidance.instructions import load_instructor

log = logging.getLogger(__name__)

CACHE_GROUP = "instructor_labels"
_TEMP_TAG = "instructor-labels"


def instructor_hash(options: Mapping[str, Any]) -> str:
    """sha256 of the Instructor's content: its checkpoint folder (relative paths and bytes of
    every file) or archive; for `zero_shot` the options that fix the untrained VLM."""
    h = hashlib.sha256()
    if options.get("zero_shot"):
        keys = ("model_name_or_path", "vocab_from", "image_size", "seed")
        h.update(json.dumps({"zero_shot": {k: options.get(k) for k in keys}}, sort_keys=True).encode())
        return h.hexdigest()
    ref = str(options.get("checkpoint") or "")
    if not ref:
        raise ValueError("instructor options need 'checkpoint' (a saved Instructor folder or zoo:NAME) or zero_shot: true")
    from guides_pl.zoo.resolve import resolve_path

    path = Path(resolve_path(ref))
    if path.is_dir():
        for f in sorted(p for p in path.rglob("*") if p.is_file()):
            h.update(str(f.relative_to(path)).encode() + b"\0")
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
    elif path.is_file():
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    else:  # a hub name in the local cache: its name is all we have
        h.update(f"name:{ref}".encode())
    return h.hexdigest()


def _phi_hash(policy: Any) -> str:
    h = hashlib.sha256()
    for p in policy.encoder_parameters():
        h.update(p.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def gate_settings(options: Mapping[str, Any], policy: Any) -> dict[str, Any]:
    """The rollout gate's settings the relabeling uses (JSON-able; part of the cache key)."""
    period = options.get("n_action_steps") or int(getattr(policy, "n_action_steps", 1) or 1)
    return {
        "tau_sim": float(options.get("tau_sim", DEFAULT_TAU_SIM)), "gate": str(options.get("gate", "auto")),
        "clip_model": options.get("clip_model"), "gate_camera": options.get("gate_camera", "agentview"),
        "gate_reference": options.get("gate_reference", "previous"), "camera": options.get("camera", "agentview"),
        "planning_period": int(period), "every": max(1, int(options.get("every", 1))),
    }


def cache_key(inst_hash: str, settings: Mapping[str, Any], phi_hash: str | None) -> str:
    blob = json.dumps({"instructor": inst_hash, "gate": dict(settings), "phi": phi_hash}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _history(frames: Mapping[str, np.ndarray], t: int, horizon: int) -> dict[str, torch.Tensor]:
    """The rollout's observation batch at frame t: {key: (1, T_o, ...)}, the episode's first frame
    repeated before it starts; images (3, H, W) float in [0, 1] as `GuidablePolicyRollout` feeds them."""
    idx = np.clip(np.arange(t - horizon + 1, t + 1), 0, None)
    out = {}
    for k, v in frames.items():
        x = torch.as_tensor(v[idx])
        if schema.is_image_key(k):
            x = x.permute(0, 3, 1, 2).to(torch.float32) / 255.0
        out[k] = x.to(torch.float32)[None]
    return out


def gated_queries(gate: Any, policy: Any, obs: Mapping[str, np.ndarray], n: int, settings: Mapping[str, Any],
                  obs_keys: list[str]) -> list[int]:
    """The frames of one demo at which a rollout would query the Instructor."""
    gate.reset()
    period, every = settings["planning_period"], settings["every"]
    cam_key = f"{settings['gate_camera']}{schema.IMAGE_SUFFIX}"
    policy_frames = {k: obs[k] for k in obs_keys}
    horizon = int(getattr(policy, "obs_horizon", 1))
    asked = []
    for t in range(0, n, period):
        if gate.backend == "clip":
            feats = gate.features(np.asarray(obs[cam_key][t]))
        else:
            feats = gate.features(_history(policy_frames, t, horizon))
        if (gate.step(feats) and (t // period) % every == 0) or t == 0:
            asked.append(t)
    return asked


def _read_cache(path: Path, demo: str, key: str, n: int) -> tuple[np.ndarray, np.ndarray, int] | None:
    with h5py.File(path, "r") as f:
        g = f[schema.DATA_GROUP][demo].get(f"{CACHE_GROUP}/{key}")
        if g is None or int(g[schema.KEY_NEXT_ACTION].shape[0]) != n:
            return None
        dec = lambda a: np.array([s.decode() if isinstance(s, bytes) else str(s) for s in a], dtype=object)  # noqa: E731
        return dec(g[schema.KEY_CONDITION][()]), dec(g[schema.KEY_NEXT_ACTION][()]), int(g["queried"][()].sum())


def _write_cache(path: Path, entries: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]], key: str,
                 attrs: Mapping[str, str]) -> None:
    """Add `{demo: (condition, next_action, queried)}` under `key`, atomically (copy, write, rename)."""
    str_dt = h5py.string_dtype(encoding="utf-8")
    with atomic_edit(path, _TEMP_TAG) as tmp, h5py.File(tmp, "r+") as f:
        for demo, (cond, nxt, queried) in entries.items():
            parent = f[schema.DATA_GROUP][demo].require_group(CACHE_GROUP)
            if key in parent:
                del parent[key]
            g = parent.create_group(key)
            g.create_dataset(schema.KEY_CONDITION, data=[str(s) for s in cond], dtype=str_dt)
            g.create_dataset(schema.KEY_NEXT_ACTION, data=[str(s) for s in nxt], dtype=str_dt)
            g.create_dataset("queried", data=np.asarray(queried, dtype=bool))
            for k, v in attrs.items():
                g.attrs[k] = v
        f.flush()


def relabel_with_instructor(dm: Any, options: Mapping[str, Any], field: str = schema.KEY_NEXT_ACTION,
                            policy: Any = None, batch_size: int = 16, mode: str = "instructor",
                            mixed_p: float = 0.5) -> dict[str, float]:
    """Replace the data module's labels by the Instructor's gated answers (or mix them in).

    Args:
        dm: a set-up `RobomimicDataModule`.
        options: {"checkpoint" | "zero_shot", "camera" (the Instructor's, default "agentview"),
            "tau_sim", "gate" ("auto" | "phi" | "clip"), "clip_model", "gate_camera",
            "gate_reference", "n_action_steps" (planning period; default the policy's), "every"
            (query at most every k-th planning step)}, as the rollout policy's options.
        policy: the `GuidablePolicy` whose φ the "phi" gate reads (the one being fine-tuned).
        mode: "instructor" (answers replace both label fields) or "mixed" (`field` becomes a
            :class:`MixedLabels`: each window draws the Instructor's answer with probability `mixed_p`).

    Returns:
        {"frames", "queries", "query_rate", "cached_demos", "computed_demos"}.
    """
    store = getattr(getattr(dm, "train_dataset", None), "store", None)
    if store is None:
        raise RuntimeError("relabel_with_instructor: the data module is not set up (no train_dataset.store)")
    # φ's gate features as at rollout, where the policy is in eval mode (no dropout in them)
    modes = {m: m.training for m in policy.modules()} if policy is not None else {}
    if policy is not None:
        policy.eval()
    try:
        return _relabel(dm, store, options, field, policy, batch_size, mode, mixed_p)
    finally:
        for m, training in modes.items():
            m.training = training


def _relabel(dm: Any, store: Any, options: Mapping[str, Any], field: str, policy: Any, batch_size: int, mode: str,
             mixed_p: float) -> dict[str, float]:
    settings = gate_settings(options, policy)
    gate = build_gate(settings["tau_sim"], backend=settings["gate"], clip_model=settings["clip_model"], policy=policy,
                      reference=settings["gate_reference"])
    inst_hash = instructor_hash(options)
    key = cache_key(inst_hash, settings, _phi_hash(policy) if gate.backend == "phi" else None)
    attrs = {"instructor_hash": inst_hash, "gate": json.dumps(settings, sort_keys=True), "gate_backend": gate.backend}
    image_key = f"{settings['camera']}{schema.IMAGE_SUFFIX}" if settings["camera"] else None
    obs_keys = list(getattr(policy, "obs_keys", None) or getattr(getattr(policy, "phi", None), "shapes", {}) or [])
    n_total = int(store.offsets[-1])
    cond, nxt = np.empty(n_total, dtype=object), np.empty(n_total, dtype=object)
    instructor, queries, cached, computed = None, 0, 0, 0
    for file_id, path in enumerate(dm.paths):
        path = Path(path)
        task = dm.task_descriptions[file_id]
        new: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for d in np.flatnonzero(store.demo_file == file_id):
            demo, start = store.demo_name[d], int(store.offsets[d])
            n = int(store.offsets[d + 1]) - start
            hit = _read_cache(path, demo, key, n)
            if hit is not None:
                cond[start:start + n], nxt[start:start + n] = hit[0], hit[1]
                queries += hit[2]
                cached += 1
                continue
            if instructor is None:
                instructor = load_instructor(options)
            with h5py.File(path, "r") as f:
                grp = f[schema.DATA_GROUP][demo][schema.KEY_OBS]
                if image_key is not None and image_key not in grp:
                    raise KeyError(f"{path}: demo {demo} has no 'obs/{image_key}' for the Instructor "
                                   f"(collect with --cameras {settings['camera']})")
                needed = set(obs_keys) | {schema.EEF_POS, schema.GRIPPER_QPOS} | ({image_key} if image_key else set())
                if gate.backend == "clip":
                    needed.add(f"{settings['gate_camera']}{schema.IMAGE_SUFFIX}")
                obs = {k: grp[k][()] for k in needed if k in grp}
            asked = gated_queries(gate, policy, obs, n, settings, obs_keys)
            outs = instructor.generate(
                [obs[image_key][t] if image_key else None for t in asked],
                [{k: obs[k][t] for k in (schema.EEF_POS, schema.GRIPPER_QPOS)} for t in asked],
                [task] * len(asked), batch_size=batch_size,
            )
            by_t = dict(zip(asked, outs, strict=True))
            c, a, last = np.empty(n, dtype=object), np.empty(n, dtype=object), None
            for t in range(n):
                last = by_t.get(t, last)
                c[t], a[t] = last.condition or last.raw, last.next_action or last.raw
            cond[start:start + n], nxt[start:start + n] = c, a
            new[demo] = (c, a, np.isin(np.arange(n), asked))
            queries += len(asked)
            computed += 1
        if new:
            _write_cache(path, new, key, attrs)
    if mode == "mixed":
        labels = {schema.KEY_CONDITION: store.condition, schema.KEY_NEXT_ACTION: store.next_action}[field]
        if labels is None:
            raise KeyError(f"instruction_source 'mixed' needs the stored labels 'instructions/{field}' (run `guides-pl label`)")
        setattr(store, field, MixedLabels(np.asarray(labels, dtype=object),
                                          cond if field == schema.KEY_CONDITION else nxt, mixed_p))
    else:
        store.condition, store.next_action = cond, nxt
    stats = {"frames": float(n_total), "queries": float(queries), "query_rate": queries / max(n_total, 1),
             "cached_demos": float(cached), "computed_demos": float(computed)}
    log.info("Instructor labels (%s, key %s): %d frames, %d queries, %d demos from the cache, %d computed",
             mode, key, n_total, queries, cached, computed)
    return stats


class MixedLabels:
    """Per-frame labels that, indexed, give each requested frame the stored label or the
    Instructor's answer (probability `p`), drawn afresh at every access: every window of every
    epoch draws its own. The generator is seeded from torch's seed of the reading process (the
    main process, or each DataLoader worker), so `seed_everything` makes the draws reproducible."""

    def __init__(self, labels: np.ndarray, instructor: np.ndarray, p: float) -> None:
        if labels.shape != instructor.shape:
            raise ValueError(f"{labels.shape[0]} labels for {instructor.shape[0]} Instructor answers")
        self.labels, self.instructor, self.p = labels, instructor, float(p)
        self._rng: np.random.Generator | None = None
        self._pid: int | None = None

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, idx: Any) -> np.ndarray:
        if self._pid != os.getpid():
            self._rng, self._pid = np.random.default_rng(torch.initial_seed() % 2**63), os.getpid()
        pick = self._rng.random(np.shape(idx)) < self.p
        return np.where(pick, self.instructor[idx], self.labels[idx])

    def tolist(self) -> list[str]:
        """Every text a window can get (the text encoder precomputes these)."""
        return [*self.labels.tolist(), *self.instructor.tolist()]

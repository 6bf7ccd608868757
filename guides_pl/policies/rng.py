"""RNG states as plain tensors and lists, so they survive `torch.load(weights_only=True)`.

Lightning does not checkpoint random-number generators; exact resume needs them (the sampler's
permutation, dropout masks and crop offsets are drawn from them). Every training module of the
package (base policies, guidance fine-tunes) stores :func:`capture_training_rng` in its
checkpoints and restores it with :func:`restore_training_rng` when the next epoch starts.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch


def capture_rng_state() -> dict[str, Any]:
    """Python, numpy, torch (CPU and CUDA) generator states, weights_only-safe."""
    np_state = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state: dict[str, Any] = {
        "python": [py_version, list(py_state), py_gauss],
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state`."""
    py_version, py_state, py_gauss = state["python"]
    random.setstate((py_version, tuple(py_state), py_gauss))
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def train_loader_generators(trainer: Any) -> list[torch.Generator]:
    """Explicit generators of a Trainer's training loaders (a seeded `DataLoader(generator=...)`
    shuffles and seeds its workers from its own generator, not the global RNG)."""
    if trainer is None:
        return []
    try:
        loaders = trainer.train_dataloader
    except (AttributeError, RuntimeError):
        return []
    found: dict[int, torch.Generator] = {}
    for dl in _flatten_loaders(loaders):
        sampler = getattr(dl, "sampler", None)
        batch_sampler = getattr(dl, "batch_sampler", None)
        candidates = [
            getattr(dl, "generator", None),
            getattr(sampler, "generator", None),
            getattr(getattr(sampler, "base", None), "generator", None),
            getattr(getattr(batch_sampler, "sampler", None), "generator", None),
        ]
        for g in candidates:
            if isinstance(g, torch.Generator):
                found.setdefault(id(g), g)
    return list(found.values())


def capture_training_rng(trainer: Any) -> dict[str, Any]:
    """:func:`capture_rng_state` plus the states of the training loaders' generators."""
    state = capture_rng_state()
    state["loader_generators"] = [g.get_state() for g in train_loader_generators(trainer)]
    return state


def restore_training_rng(trainer: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_training_rng`; call it when a training epoch starts (sanity-check
    validation and setup between the checkpoint load and then would consume random numbers)."""
    restore_rng_state(state)
    for gen, gen_state in zip(train_loader_generators(trainer), state.get("loader_generators", []), strict=False):
        gen.set_state(gen_state)


def _flatten_loaders(obj: Any) -> list[Any]:
    if obj is None:
        return []
    if isinstance(obj, Mapping):
        return [x for v in obj.values() for x in _flatten_loaders(v)]
    if isinstance(obj, list | tuple):
        return [x for v in obj for x in _flatten_loaders(v)]
    return [obj]

"""Reuse per-frame work across the overlapping windows of a rollout.

A rollout feeds a policy windows of `T` frames that overlap: window t+1 is window t slid by one
frame (or, when a gate and the policy both call φ at one planning step, the same window again).
The observation encoder maps every frame on its own, so its output for the `T - 1` shared frames
is already known. :class:`WindowCache` keeps the last window's inputs and per-frame outputs and
decides by *content* (`torch.equal` on the normalized inputs, not by who calls), so it is exact
by construction for any caller:

* same window as last time → the stored per-frame outputs (and any memoized φ output);
* last window slid by one frame → the stored outputs of frames 1..T-1 + the new frame's, computed
  alone (equal to the full computation up to float rounding of a batch of 1 vs T rows);
* anything else → recomputed.

It is only consulted where reuse is safe: eval mode, no autograd, batch ≤ `max_batch` (rollouts
are batch 1), and parameters not modified since the entry was stored (their `_version` counters,
bumped by every in-place update such as an optimizer step or `load_state_dict`). Stored inputs are
copies, so a caller mutating its buffers in place cannot make the cache stale.

Summing the parameters' versions walks the module tree (~0.15 ms for the BC-Transformer, as much
as the rest of a cache hit). A caller that calls φ several times for one decision and knows that
nothing can update the parameters in between (a guided rollout's gate, then `act`, at one planning
step) wraps the calls in :meth:`WindowCache.pinned`: the versions are summed once, at the first
call inside.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager

import torch
from torch import Tensor, nn


class WindowCache:
    """Per-frame outputs of the last window (see the module docstring).

    Args:
        max_batch: largest batch the cache stores (larger batches are computed afresh).
    """

    def __init__(self, max_batch: int = 1) -> None:
        self.max_batch = max_batch
        self.clear()
        self.hits = {"same": 0, "slide": 0, "miss": 0}
        self.version_walks = 0  # how many times the parameters' versions were summed
        self._pin_depth = 0
        self._pinned_version: int | None = None

    def clear(self) -> None:
        self._inputs: dict[str, Tensor] | None = None
        self._frames: Tensor | None = None
        self._version: int | None = None
        self._memo: dict[object, Tensor] = {}

    @staticmethod
    def usable(module: nn.Module, batch: int, max_batch: int) -> bool:
        return not module.training and not torch.is_grad_enabled() and batch <= max_batch

    def frames(self, inputs: dict[str, Tensor], params: Iterable[nn.Parameter],
               compute: Callable[[dict[str, Tensor]], Tensor]) -> tuple[Tensor, bool]:
        """Per-frame outputs for `inputs` {key: (B, T, *shape)} → ((B, T, E), same_window).

        `compute(inputs)` maps {key: (B, T', *shape)} to (B, T', E), frame by frame. Inside
        :meth:`pinned`, `params` is read at the first call only."""
        version = self._version_of(params)
        prev = self._inputs
        same = slide = False
        if prev is not None and self._version == version and prev.keys() == inputs.keys() and all(
            prev[k].shape == v.shape and prev[k].dtype == v.dtype and prev[k].device == v.device
            for k, v in inputs.items()
        ):
            same = all(torch.equal(prev[k], v) for k, v in inputs.items())
            slide = not same and all(torch.equal(prev[k][:, 1:], v[:, :-1]) for k, v in inputs.items())
        if same:
            self.hits["same"] += 1
            return self._frames, True
        if slide:
            self.hits["slide"] += 1
            new = compute({k: v[:, -1:] for k, v in inputs.items()})
            out = torch.cat([self._frames[:, 1:], new], dim=1)
        else:
            self.hits["miss"] += 1
            out = compute(inputs)
        self._inputs = {k: v.clone() for k, v in inputs.items()}
        self._frames, self._version, self._memo = out, version, {}
        return out, False

    def _version_of(self, params: Iterable[nn.Parameter]) -> int:
        if self._pin_depth and self._pinned_version is not None:
            return self._pinned_version  # `params` (a lazy generator) is never walked
        self.version_walks += 1
        version = sum(p._version for p in params)
        if self._pin_depth:
            self._pinned_version = version
        return version

    @contextmanager
    def pinned(self) -> Iterator[None]:
        """A block in which the caller guarantees no parameter is updated: the parameters'
        versions are summed at the first `frames` call inside and reused by the later ones.
        Nests; the versions are read afresh at the first call after the outermost block."""
        self._pin_depth += 1
        try:
            yield
        finally:
            self._pin_depth -= 1
            if not self._pin_depth:
                self._pinned_version = None

    def memo(self, key: object, same_window: bool, compute: Callable[[], Tensor]) -> Tensor:
        """`compute()` for the current window, reused while the window stays the same (`key`
        tells apart different functions of the window, e.g. φ with and without `last_only`)."""
        if not same_window or key not in self._memo:
            self._memo[key] = compute()
        return self._memo[key]

    def has(self, key: object) -> bool:
        """Whether `memo(key, ...)` holds a value for the current window."""
        return key in self._memo

    def get(self, key: object) -> Tensor:
        return self._memo[key]

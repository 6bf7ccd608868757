"""The Reflector's trigger: Conf(a) from token logits and the `Conf(a) < tau` test.

The paper scores an Instructor answer by the mean, over the L tokens of its Next Action, of the
largest softmax probability of each token's logit vector:

    Conf(a) = 1/L * sum_t max(softmax(a_t))

:func:`action_confidence` computes it from logits (and an optional token mask, so a padded batch
of generations can be scored at once); :class:`ConfidenceTrigger` decides whether to reflect.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

__all__ = ["ConfidenceTrigger", "action_confidence", "confidence_from_scores"]


def action_confidence(logits: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Conf(a): mean over action tokens of the max softmax probability.

    Args:
        logits: `(L, V)` for one sequence or `(B, L, V)` for a batch; any float dtype (computed
            in float32 so bf16 logits do not round the probabilities).
        mask: `(L,)` or `(B, L)` bool, True for tokens that belong to the action. Without it
            every position counts.

    Returns:
        `()` for `(L, V)` input, `(B,)` for `(B, L, V)`; values in `(0, 1]`. A sequence with no
        action token gets NaN (there is nothing to be confident about, and 0 or 1 would be a lie
        the trigger could not tell apart from a real score).
    """
    if logits.dim() not in (2, 3):
        raise ValueError(f"logits must be (L, V) or (B, L, V), got shape {tuple(logits.shape)}")
    single = logits.dim() == 2
    if single:
        logits = logits.unsqueeze(0)
        mask = None if mask is None else mask.unsqueeze(0)
    top = torch.softmax(logits.float(), dim=-1).amax(dim=-1)  # (B, L)
    if mask is None:
        mask = torch.ones_like(top, dtype=torch.bool)
    if mask.shape != top.shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} does not match logits {tuple(logits.shape[:-1])}")
    mask = mask.to(torch.bool)
    count = mask.sum(dim=-1)
    conf = (top * mask).sum(dim=-1) / count.clamp(min=1)
    conf = torch.where(count > 0, conf, torch.full_like(conf, float("nan")))
    return conf[0] if single else conf


def confidence_from_scores(scores: Sequence[torch.Tensor], mask: torch.Tensor | None = None) -> torch.Tensor:
    """Conf(a) from `model.generate(..., output_scores=True).scores` (a tuple of L `(B, V)` tensors).

    Args:
        scores: per generated step, `(B, V)` logits (use the *raw* logits, `output_logits=True`,
            when sampling processors such as temperature would distort them).
        mask: `(B, L)` bool over generated tokens, True for the action tokens.

    Returns:
        `(B,)` confidences.
    """
    if len(scores) == 0:
        raise ValueError("no generation scores: the model generated no token")
    return action_confidence(torch.stack(list(scores), dim=1), mask)


@dataclass(frozen=True)
class ConfidenceTrigger:
    """Reflect when `Conf(a) < tau`.

    A NaN confidence (no action tokens, e.g. an unparseable answer) triggers reflection too:
    an answer without a Next Action is exactly the case the Reflector exists for.
    """

    tau: float = 0.7

    def __post_init__(self) -> None:
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"tau must be in [0, 1], got {self.tau}")

    def __call__(self, confidence: float | None) -> bool:
        if confidence is None or math.isnan(float(confidence)):
            return True
        return float(confidence) < self.tau

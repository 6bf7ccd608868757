"""Prompt messages + images → model tensors, the same way for training and generation.

Any HF VLM processor with a chat template works: the prompt is rendered by
`apply_chat_template(..., add_generation_prompt=True)`, the training target is appended after it
and closed with the tokenizer's EOS, and labels are -100 everywhere except the answer tokens.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

IGNORE_INDEX = -100


def _fill_missing_images(images: Sequence[np.ndarray | None]) -> list[np.ndarray] | None:
    """None when no sample has an image; otherwise blanks (zeros) for the missing ones, sized
    like the others, so one batch has one layout."""
    present = [im for im in images if im is not None]
    if not present:
        return None
    shape = present[0].shape
    return [np.asarray(im, dtype=np.uint8) if im is not None else np.zeros(shape, np.uint8) for im in images]


def _render(processor: Any, messages: Sequence[list[dict[str, Any]]], with_image: bool) -> list[str]:
    texts = []
    for m in messages:
        if not with_image:
            m = [{**msg, "content": [c for c in msg["content"] if c.get("type") != "image"]}
                 if isinstance(msg["content"], list) else msg for msg in m]
        texts.append(processor.apply_chat_template(m, tokenize=False, add_generation_prompt=True))
    return texts


def encode_prompts(
    processor: Any, messages: Sequence[list[dict[str, Any]]], images: Sequence[np.ndarray | None]
) -> dict[str, torch.Tensor]:
    """Left-padded prompt batch for `generate` ({input_ids (B, L), attention_mask, pixel_values, ...})."""
    imgs = _fill_missing_images(images)
    texts = _render(processor, messages, with_image=imgs is not None)
    tok = processor.tokenizer
    old = tok.padding_side
    tok.padding_side = "left"
    try:
        batch = processor(text=texts, images=imgs, return_tensors="pt", padding=True)
    finally:
        tok.padding_side = old
    return dict(batch)


def encode_training(
    processor: Any,
    messages: Sequence[list[dict[str, Any]]],
    images: Sequence[np.ndarray | None],
    answers: Sequence[str],
    max_length: int | None = None,
) -> dict[str, torch.Tensor]:
    """Right-padded prompt+answer batch with `labels` (B, L): the answer tokens and the closing EOS
    are supervised, the prompt (image tokens included) and padding are IGNORE_INDEX."""
    imgs = _fill_missing_images(images)
    prompts = _render(processor, messages, with_image=imgs is not None)
    tok = processor.tokenizer
    eos = tok.eos_token or ""
    full = [p + " " + a.strip() + eos for p, a in zip(prompts, answers, strict=True)]
    old = tok.padding_side
    tok.padding_side = "right"
    try:
        batch = dict(processor(text=full, images=imgs, return_tensors="pt", padding=True))
        prompt_ids = processor(text=prompts, images=imgs, return_tensors="pt", padding=True)
    finally:
        tok.padding_side = old
    prompt_len = prompt_ids["attention_mask"].sum(dim=1)  # (B,)
    ids, mask = batch["input_ids"], batch["attention_mask"]
    positions = torch.arange(ids.shape[1]).unsqueeze(0)
    labels = ids.clone()
    labels[(positions < prompt_len.unsqueeze(1)) | (mask == 0)] = IGNORE_INDEX
    if max_length is not None and ids.shape[1] > max_length:
        # Truncate from the right; the prompt is never cut (image tokens must stay whole).
        for k in ("input_ids", "attention_mask", "mm_token_type_ids", "token_type_ids"):
            if k in batch and batch[k].dim() == 2:
                batch[k] = batch[k][:, :max_length]
        labels = labels[:, :max_length]
    batch["labels"] = labels
    return batch

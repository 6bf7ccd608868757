"""Prompt messages + images → model tensors, the same way for training and generation.

Any HF VLM processor with a chat template works: the prompt is rendered by
`apply_chat_template(..., add_generation_prompt=True)`; the training text is the same conversation
with the answer as the assistant's turn, rendered by the same template (so the answer closes with
the family's end-of-turn token: `<|im_end|>`, `<end_of_utterance>`, `</s>`), and labels are -100
everywhere except the answer tokens. What differs per family is in `families.py`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from guides_pl.instructor.families import SEQUENCE_KEYS

IGNORE_INDEX = -100


def _fill_missing_images(images: Sequence[np.ndarray | None]) -> list[np.ndarray] | None:
    """None when no sample has an image; otherwise blanks (zeros) for the missing ones, sized
    like the others, so one batch has one layout."""
    present = [im for im in images if im is not None]
    if not present:
        return None
    shape = present[0].shape
    return [np.asarray(im, dtype=np.uint8) if im is not None else np.zeros(shape, np.uint8) for im in images]


def _strip_images(m: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**msg, "content": [c for c in msg["content"] if c.get("type") != "image"]}
            if isinstance(msg["content"], list) else msg for msg in m]


def _render(processor: Any, messages: Sequence[list[dict[str, Any]]], with_image: bool) -> list[str]:
    return [processor.apply_chat_template(m if with_image else _strip_images(m), tokenize=False,
                                          add_generation_prompt=True) for m in messages]


def _render_with_answer(processor: Any, messages: list[dict[str, Any]], answer: str, prompt: str,
                        with_image: bool) -> str:
    """Prompt + answer as the template writes an assistant turn, trailing whitespace dropped.

    Templates whose conversation does not start with their generation prompt fall back to
    prompt + " " + answer + EOS."""
    from jinja2 import TemplateError

    m = messages if with_image else _strip_images(messages)
    for content in ([{"type": "text", "text": answer.strip()}], answer.strip()):  # parts, then a plain string
        try:
            full = processor.apply_chat_template([*m, {"role": "assistant", "content": content}], tokenize=False,
                                                 add_generation_prompt=False).rstrip()
        except (TemplateError, TypeError, KeyError, ValueError):
            continue
        if full.startswith(prompt) and len(full) > len(prompt):
            return full
    return prompt + " " + answer.strip() + (processor.tokenizer.eos_token or "")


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
    full = [_render_with_answer(processor, m, a, p, imgs is not None)
            for m, a, p in zip(messages, answers, prompts, strict=True)]
    old = tok.padding_side
    tok.padding_side = "right"
    try:
        batch = dict(processor(text=full, images=imgs, return_tensors="pt", padding=True))
        prompt_ids = processor(text=prompts, images=imgs, return_tensors="pt", padding=True)
    finally:
        tok.padding_side = old
    prompt_len = prompt_ids["attention_mask"].sum(dim=1)  # (B,)
    ids, mask = batch["input_ids"], batch["attention_mask"]
    for b in range(ids.shape[0]):  # the prompt must tokenize the same alone and with its answer
        n = int(prompt_len[b])
        if not torch.equal(ids[b, :n], prompt_ids["input_ids"][b, :n]):
            raise ValueError(f"{type(processor).__name__}: the prompt tokenizes differently with the answer "
                             f"appended (sample {b}); the label mask would be misplaced")
    positions = torch.arange(ids.shape[1]).unsqueeze(0)
    labels = ids.clone()
    labels[(positions < prompt_len.unsqueeze(1)) | (mask == 0)] = IGNORE_INDEX
    if max_length is not None and ids.shape[1] > max_length:
        # Truncate from the right; the prompt is never cut (image tokens must stay whole).
        for k in SEQUENCE_KEYS:
            if k in batch and batch[k].dim() == 2:
                batch[k] = batch[k][:, :max_length]
        labels = labels[:, :max_length]
    batch["labels"] = labels
    return batch

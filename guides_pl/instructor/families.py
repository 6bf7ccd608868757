"""What differs between VLM families at run time, in one place.

`InstructorModule`, `processing` and `Instructor` call these helpers instead of branching on a
model class. Known families (by `config.model_type`):

| family | image tokens in `input_ids` | `pixel_values` | extra inputs |
|---|---|---|---|
| llava (the tiny default) | `<image>` × (S/p)² | (B, 3, S, S) | — |
| qwen2_vl / qwen2_5_vl | `<|vision_start|>` `<|image_pad|>` × (h·w/merge²) `<|vision_end|>` | (Σ patches, 3·T·p·p), all images concatenated, not batch-first | `image_grid_thw` (n_images, 3), `mm_token_type_ids` (B, L) |
| idefics3 (SmolVLM) | `<fake_token_around_image>` `<row_i_col_j>`/`<global-img>` `<image>` × seq_len per tile | (B, n_tiles, 3, S, S) | `pixel_attention_mask` (B, n_tiles, S, S) |

Common rules: prompts are left-padded for generation, right-padded for training (the tokenizer's
saved `padding_side` is ignored); generation stops at any of the family's end-of-turn tokens
(`<|im_end|>`, `<end_of_utterance>`, `</s>`) as well as the tokenizer's EOS and the model's
`generation_config.eos_token_id`; floating inputs are cast to the model's dtype (a bf16 model gets
bf16 `pixel_values`), integer ones (grids, masks, ids) only move device.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

# Batch keys laid out (B, L) like `input_ids`: truncating a batch cuts these (never
# `pixel_values`, which Qwen2-VL concatenates over images instead of stacking per sample).
SEQUENCE_KEYS = ("input_ids", "attention_mask", "mm_token_type_ids", "token_type_ids")


@dataclass(frozen=True)
class Family:
    """Per-family facts.

    Attributes:
        name: family name (`config.model_type`).
        lm_prefixes: module-name parts that mark the language model (LoRA targets live there).
        end_of_turn: tokens that close an assistant turn in the family's chat template.
    """

    name: str
    lm_prefixes: tuple[str, ...] = ("language_model", "text_model")
    end_of_turn: tuple[str, ...] = ()


GENERIC = Family("generic", end_of_turn=("</s>", "<|im_end|>", "<end_of_utterance>", "<|eot_id|>"))
FAMILIES: dict[str, Family] = {
    "llava": Family("llava", end_of_turn=("</s>",)),
    "qwen2_vl": Family("qwen2_vl", end_of_turn=("<|im_end|>",)),
    "qwen2_5_vl": Family("qwen2_5_vl", end_of_turn=("<|im_end|>",)),
    "idefics3": Family("idefics3", end_of_turn=("<end_of_utterance>",)),
    "smolvlm": Family("smolvlm", end_of_turn=("<end_of_utterance>",)),
}


def _config(model: nn.Module) -> Any:
    base = getattr(model, "get_base_model", None)  # a peft wrapper: look at the model inside
    return (base() if callable(base) else model).config


def family_of(model: nn.Module) -> Family:
    """The Family of a transformers VLM (or a peft model around one); GENERIC when unknown."""
    return FAMILIES.get(getattr(_config(model), "model_type", ""), GENERIC)


def stop_token_ids(model: nn.Module, tokenizer: Any) -> set[int]:
    """Token ids that end an answer: the family's end-of-turn tokens present in the vocabulary,
    the tokenizer's EOS and pad, and `generation_config.eos_token_id` (an int or a list)."""
    ids: set[int] = {t for t in (tokenizer.eos_token_id, tokenizer.pad_token_id) if t is not None}
    gen = getattr(model, "generation_config", None)
    eos = getattr(gen, "eos_token_id", None)
    ids |= set(eos) if isinstance(eos, (list, tuple)) else ({eos} if eos is not None else set())
    vocab = tokenizer.get_vocab()
    ids |= {vocab[t] for t in family_of(model).end_of_turn if t in vocab}
    return ids


def model_dtype(model: nn.Module) -> torch.dtype:
    """The dtype of the model's own floating weights (LoRA adapters, often float32 over a bf16
    base, are skipped)."""
    return next((p.dtype for n, p in model.named_parameters() if p.is_floating_point() and "lora_" not in n),
                torch.float32)


def to_model(batch: Mapping[str, Any], model: nn.Module) -> dict[str, Any]:
    """Move a processor batch to the model's device; cast floating tensors to its dtype.

    LoRA adapters kept in float32 over a bf16 base do not change the base dtype, which is what
    the vision tower's convolution needs to see."""
    param = next(model.parameters())
    dtype = model_dtype(model)
    out: dict[str, Any] = {}
    for k, v in batch.items():
        if torch.is_tensor(v):
            v = v.to(param.device, dtype=dtype) if v.is_floating_point() else v.to(param.device)
        out[k] = v
    return out

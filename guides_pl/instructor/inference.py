"""`Instructor`: batched generation of (Condition, Next Action) with the paper's confidence.

Conf(a) = (1/L) Σ_t max softmax(a_t) over the L tokens of the Next Action (paper, Reflector).
Greedy decoding; raw logits come from `generate(output_logits=True)`. Results are cached on the
exact inputs (image bytes, state arrays, task, extra context), so a rollout that re-queries an
unchanged scene costs nothing. Unparsed answers get confidence 0, so the Reflector triggers.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from guides_pl.instructor.families import stop_token_ids, to_model
from guides_pl.instructor.parser import next_action_span, parse_instruction
from guides_pl.instructor.processing import encode_prompts
from guides_pl.instructor.prompt import build_messages
from guides_pl.zoo.resolve import is_zoo_ref, resolve_path

META_FILE = "guides_pl_instructor.json"
ARCHIVE_STAMP = ".archive_sha256"  # in a folder extracted from an archive: that archive's sha256
FORMAT_VERSION = 1


@dataclass(frozen=True)
class InstructorOutput:
    condition: str
    next_action: str
    confidence: float
    chain_of_thought: str
    parsed: bool
    raw: str


def _cache_key(image: np.ndarray | None, state: Mapping[str, np.ndarray], task: str, extra: str | None) -> str:
    h = hashlib.sha1()
    if image is not None:
        a = np.ascontiguousarray(image)
        h.update(str(a.shape).encode() + str(a.dtype).encode() + a.tobytes())
    for k in sorted(state):
        a = np.ascontiguousarray(np.asarray(state[k], dtype=np.float32))
        h.update(k.encode() + a.tobytes())
    h.update(b"\0" + task.encode() + b"\0" + (extra or "").encode())
    return h.hexdigest()


class Instructor:
    """A VLM that answers the Instructor prompt.

    Args:
        model: a transformers VLM (or a peft model around one).
        processor: its processor (chat template, tokenizer, image processor).
        max_new_tokens: generation budget per answer.
        cache_size: most cached answers (LRU); 0 disables the cache.
        meta: provenance saved by `save_pretrained` (base model, finetune mode, prompt_style).
    """

    def __init__(
        self,
        model: nn.Module,
        processor: Any,
        max_new_tokens: int = 64,
        cache_size: int = 4096,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.model = model.eval()
        self.processor = processor
        self.max_new_tokens = max_new_tokens
        self.cache_size = cache_size
        self.meta = dict(meta or {})
        self.prompt_style = str(self.meta.get("prompt_style", "full"))
        self._cache: OrderedDict[str, InstructorOutput] = OrderedDict()
        self.cache_hits = 0

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    # --- generation -----------------------------------------------------------------------------
    @torch.no_grad()
    def _generate_raw(
        self, messages: Sequence[list[dict[str, Any]]], images: Sequence[np.ndarray | None]
    ) -> list[tuple[str, float]]:
        """(answer text, Conf of its Next Action) per query, one batched greedy `generate`."""
        batch = to_model(encode_prompts(self.processor, messages, images), self.model)
        tok = self.processor.tokenizer
        eos = stop_token_ids(self.model, tok)
        out = self.model.generate(
            **batch, max_new_tokens=self.max_new_tokens, do_sample=False, output_logits=True,
            return_dict_in_generate=True, pad_token_id=tok.pad_token_id, eos_token_id=sorted(eos),
        )
        prompt_len = batch["input_ids"].shape[1]
        new = out.sequences[:, prompt_len:].cpu()  # (B, L)
        logits = torch.stack(out.logits, dim=1).float().cpu()  # (B, L, V)
        max_prob = logits.softmax(dim=-1).max(dim=-1).values  # (B, L)
        results = []
        for b in range(new.shape[0]):
            ids = new[b].tolist()
            n = next((i for i, t in enumerate(ids) if t in eos), len(ids))
            ids = ids[:n]
            text = tok.decode(ids, skip_special_tokens=True)
            results.append((text, self._confidence(ids, text, max_prob[b, :n])))
        return results

    def _confidence(self, ids: list[int], text: str, max_prob: torch.Tensor) -> float:
        span = next_action_span(text)
        if span is None or not ids:
            return 0.0
        tok = self.processor.tokenizer
        # Character end of each token's decoded prefix; tokens overlapping the span count.
        ends = [len(tok.decode(ids[: i + 1], skip_special_tokens=True)) for i in range(len(ids))]
        starts = [0, *ends[:-1]]
        sel = [i for i in range(len(ids)) if ends[i] > span[0] and starts[i] < span[1] and ends[i] > starts[i]]
        if not sel:
            return 0.0
        return float(max_prob[sel].mean())

    def generate(
        self,
        images: Sequence[np.ndarray | None],
        states: Sequence[Mapping[str, np.ndarray]],
        tasks: Sequence[str],
        extra_context: Sequence[str | None] | None = None,
        batch_size: int = 16,
    ) -> list[InstructorOutput]:
        """One InstructorOutput per query.

        Args:
            images: (H, W, 3) uint8 per query, or None (a blank image is used in mixed batches).
            states: obs dicts with `robot0_eef_pos` (3,) and `robot0_gripper_qpos` (2,).
            tasks: task descriptions.
            extra_context: per query, text placed after the seed's "Here are some examples ..."
                sentence (the Reflector's retrieved examples), or None.
        """
        n = len(images)
        if not (len(states) == len(tasks) == n):
            raise ValueError(f"generate: {n} images, {len(states)} states, {len(tasks)} tasks")
        extras = list(extra_context) if extra_context is not None else [None] * n
        if len(extras) != n:
            raise ValueError(f"generate: {len(extras)} extra_context entries for {n} queries")
        keys = [_cache_key(images[i], states[i], tasks[i], extras[i]) for i in range(n)]
        results: dict[int, InstructorOutput] = {}
        todo = []
        for i, k in enumerate(keys):
            if self.cache_size and k in self._cache:
                self._cache.move_to_end(k)
                results[i] = self._cache[k]
                self.cache_hits += 1
            else:
                todo.append(i)
        for s in range(0, len(todo), batch_size):
            idx = todo[s : s + batch_size]
            msgs = [
                build_messages(tasks[i], states[i], has_image=images[i] is not None, extra_context=extras[i],
                               style=self.prompt_style)
                for i in idx
            ]
            for i, (text, conf) in zip(idx, self._generate_raw(msgs, [images[i] for i in idx]), strict=True):
                p = parse_instruction(text)
                out = InstructorOutput(p.condition, p.next_action, conf if p.parsed else 0.0, p.chain_of_thought, p.parsed, text)
                results[i] = out
                if self.cache_size:
                    self._cache[keys[i]] = out
                    if len(self._cache) > self.cache_size:
                        self._cache.popitem(last=False)
        return [results[i] for i in range(n)]

    def complete_many(
        self, messages: Sequence[list[dict[str, Any]]], images: Sequence[np.ndarray | None] | None = None
    ) -> list[str | None]:
        """Chat backend for `VLMLabeler` (a local transformers model as the stage-1 labeler)."""
        imgs = list(images) if images is not None else [None] * len(messages)
        return [text for text, _ in self._generate_raw(list(messages), imgs)]

    # --- persistence ----------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path, merge_lora: bool | None = None) -> Path:
        """Write weights (safetensors), processor/tokenizer and `guides_pl_instructor.json`.

        A peft model is saved as its adapter (base model named in the metadata) unless it is
        merged: `merge_lora=True`, or a tiny random-init base that exists nowhere else."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        meta = {**self.meta, "format_version": FORMAT_VERSION, "max_new_tokens": self.max_new_tokens}
        model = self.model
        is_peft = hasattr(model, "peft_config")
        if is_peft and (merge_lora or (merge_lora is None and meta.get("base_model", "tiny") == "tiny")):
            model = model.merge_and_unload()
            is_peft = False
        meta["weights"] = "lora-adapter" if is_peft else "full"
        model.save_pretrained(directory)
        self.processor.save_pretrained(directory)
        (directory / META_FILE).write_text(json.dumps(meta, indent=2))
        return directory

    @classmethod
    def from_pretrained(cls, path_or_zoo_name: str | Path, device: str | None = None, **kwargs: Any) -> Instructor:
        """Load a saved Instructor folder, an archive of one, `zoo:NAME`, or a plain HF VLM (a
        folder with `config.json` or a hub name in the local cache) used as is, with the full
        seed prompt."""
        from transformers import AutoModelForImageTextToText, AutoProcessor

        ref = str(path_or_zoo_name)
        plain = Path(ref)
        if not is_zoo_ref(ref) and (
            (plain.is_dir() and not (plain / META_FILE).exists() and (plain / "config.json").exists())
            or (not plain.exists() and ref.count("/") == 1 and not ref.startswith((".", "/")))
        ):
            from guides_pl.instructor.models import load_vlm

            model, processor = load_vlm(ref)
            if device:
                model = model.to(device)
            return cls(model, processor, meta={"base_model": ref, "finetune": "none", "prompt_style": "full"}, **kwargs)
        directory = _resolve_dir(ref)
        meta_path = directory / META_FILE
        if not meta_path.exists():
            raise FileNotFoundError(f"{directory}: no {META_FILE}; not a saved guides-pl Instructor")
        meta = json.loads(meta_path.read_text())
        if meta.get("weights") == "lora-adapter":
            from peft import PeftModel

            from guides_pl.instructor.models import load_vlm

            base, _ = load_vlm(meta["base_model"], dtype=meta.get("dtype"))
            model = PeftModel.from_pretrained(base, str(directory))
        else:
            model = AutoModelForImageTextToText.from_pretrained(str(directory))  # safetensors only
        processor = AutoProcessor.from_pretrained(str(directory))
        if device:
            model = model.to(device)
        kwargs.setdefault("max_new_tokens", int(meta.get("max_new_tokens", 64)))
        return cls(model, processor, meta=meta, **kwargs)


def _resolve_dir(ref: str) -> Path:
    """A folder for `ref`: a folder as is; `zoo:NAME` fetched first; archives extracted beside."""
    if is_zoo_ref(ref):
        ref = resolve_path(ref)
    p = Path(ref)
    if p.is_dir():
        return p
    if not p.exists():
        raise FileNotFoundError(f"Instructor not found: {ref}")
    out = p.with_name(p.name.split(".")[0] + "_extracted")
    # The extraction is keyed on the archive's content: an updated archive (a new zoo release
    # downloaded over the old file) must not be served from the old extraction.
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    stamp = out / ARCHIVE_STAMP
    if not (out / META_FILE).exists() or not stamp.is_file() or stamp.read_text().strip() != digest:
        # The project's one extractor: members checked first, temp folder then rename, nothing
        # left behind on a refused or broken archive.
        from guides_pl.zoo.archive import ArchiveError, safe_extract

        staging = out.with_name(f".{out.name}.staging")
        try:
            safe_extract(p, staging)
            inner = next((d.parent for d in staging.rglob(META_FILE)), None)
            if inner is None:
                raise ArchiveError(f"{p}: archive holds no {META_FILE}; not a saved Instructor")
            (inner / ARCHIVE_STAMP).write_text(digest)
            shutil.rmtree(out, ignore_errors=True)
            inner.rename(out)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return out

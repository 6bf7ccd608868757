"""`InstructorModule`: stage-2 fine-tuning of a VLM on 𝒫^t_str (no δM^t) → stage-1 label.

`finetune="lora"` wraps the VLM in a peft LoRA (r, alpha, dropout, target_modules; default: every
Linear of the language model) and trains only the adapters; `finetune="full"` trains every
weight. The offline tiny default (`model_name_or_path=None`) has random weights, which LoRA
cannot adapt (low-rank updates of noise learn little), so use `full` for it; LoRA is meant for a
real checkpoint (`model_name_or_path="Qwen/Qwen2-VL-2B-Instruct"` or a local folder). The loss
is on the answer tokens only. Validation also decodes a few batches and logs `val/verb_acc` (how
often the generated Next Action has the label's phase verb) and `val/exact_acc` (how often it is
the label, whole text).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import lightning.pytorch as pl
import torch
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn

from guides_pl.instructor.families import to_model
from guides_pl.instructor.inference import Instructor
from guides_pl.instructor.labelers import action_verb
from guides_pl.instructor.models import (
    build_tiny_tokenizer,
    build_tiny_vlm,
    count_parameters,
    default_corpus,
    language_model_linear_targets,
    load_vlm,
    tiny_tokenizer_from_json,
)
from guides_pl.instructor.processing import encode_training
from guides_pl.instructor.prompt import build_messages
from guides_pl.instructor.vocabulary import answers_by_file, check_round_trip, labels_corpus, unsaid_words
from guides_pl.policies.checkpoint_io import METADATA_KEY


def _instruction_sets(datamodule: Any) -> list[Any]:
    """The `InstructionDataset`s (train and valid) of an `InstructorDataModule` after its setup."""
    from torch.utils.data import ConcatDataset

    out = []
    for ds in (getattr(datamodule, "train_set", None), getattr(datamodule, "val_set", None)):
        ds = getattr(ds, "base", ds)  # a RetrievalAugmentedDataset: its labels are its base's
        if isinstance(ds, ConcatDataset):
            out += list(ds.datasets)
        elif ds is not None and hasattr(ds, "samples"):
            out.append(ds)
    return out


class InstructorModule(pl.LightningModule):
    """Fine-tune the Instructor VLM.

    Args:
        model_name_or_path: HF VLM name/folder; None builds the tiny offline Llava.
        finetune: "full" or "lora".
        lora_r, lora_alpha, lora_dropout: LoRA hyperparameters.
        lora_target_modules: module names/regex; None = all Linear layers of the language model.
        image_size: tiny model's image side (images are resized by the processor).
        tiny_text_hidden, tiny_text_layers, tiny_vision_hidden, tiny_vision_layers: tiny sizes.
        vocab_from: labeled HDF5s whose label words join the tiny tokenizer's vocabulary; None
            (the default): the training files' own labels, read when `fit` sets up the data.
            Either way `fit` refuses a training label the tokenizer cannot reproduce exactly
            (`guides_pl.instructor.vocabulary.check_round_trip`).
        lr, weight_decay, warmup_steps, lr_schedule: AdamW, linear warmup, then cosine decay to
            10% over the run (or constant).
        max_length: truncate prompt+answer to this many tokens (None: no limit).
        prompt_style: "full" (the seed's prompt) or "compact" (no constant system text; cheaper).
        max_new_tokens: generation budget (validation decoding and the saved Instructor).
        val_generate_batches: validation batches decoded for `val/verb_acc` (0: none).
        save_dir: where `on_fit_end` writes `Instructor.save_pretrained` (None: not saved).
        merge_lora_on_save: merge adapters into the base weights when saving.
        dtype: weight dtype of a loaded VLM ("bfloat16", "float32"; None: as saved).
        gradient_checkpointing: recompute each decoder layer in backward instead of keeping its
            activations (transformers' non-reentrant checkpointing; less memory, ~1/3 more compute).
    """

    def __init__(
        self,
        model_name_or_path: str | None = None,
        finetune: Literal["full", "lora"] = "full",
        lora_r: int = 8,
        lora_alpha: int = 16,
        lora_dropout: float = 0.05,
        lora_target_modules: list[str] | str | None = None,
        image_size: int = 32,
        tiny_text_hidden: int = 128,
        tiny_text_layers: int = 2,
        tiny_vision_hidden: int = 64,
        tiny_vision_layers: int = 2,
        vocab_from: list[str] | None = None,
        lr: float = 1e-3,
        weight_decay: float = 0.01,
        warmup_steps: int = 20,
        lr_schedule: Literal["cosine", "constant"] = "cosine",
        max_length: int | None = None,
        prompt_style: Literal["full", "compact"] = "full",
        max_new_tokens: int = 48,
        val_generate_batches: int = 1,
        save_dir: str | None = None,
        merge_lora_on_save: bool = False,
        dtype: str | None = None,
        gradient_checkpointing: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if model_name_or_path is None:
            corpus = default_corpus() + (labels_corpus(vocab_from) if vocab_from else [])
            model, self.processor = self._build_tiny(build_tiny_tokenizer(corpus))
            if finetune == "lora":
                rank_zero_info("InstructorModule: LoRA on the random-init tiny VLM cannot learn much; "
                               "use finetune='full' for it (LoRA is for pre-trained checkpoints).")
        else:
            model, self.processor = load_vlm(model_name_or_path, dtype=dtype)
            # from_pretrained returns the model in eval mode, and Lightning keeps submodules' modes at
            # fit start: without this, dropout (LoRA's too) would be off for the whole fine-tune
            model.train()
        if gradient_checkpointing:
            # non-reentrant: gradients reach the LoRA adapters although the frozen embeddings'
            # outputs do not require grad (the reentrant variant would silently drop them)
            model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        if finetune == "lora":
            from peft import LoraConfig, get_peft_model

            targets = lora_target_modules if lora_target_modules is not None else language_model_linear_targets(model)
            model = get_peft_model(model, LoraConfig(r=lora_r, lora_alpha=lora_alpha, lora_dropout=lora_dropout,
                                                     target_modules=targets, bias="none"))
        elif finetune != "full":
            raise ValueError(f"finetune must be 'full' or 'lora', got {finetune!r}")
        self.model = model
        trainable, total = count_parameters(model)
        self.trainable_params, self.total_params = trainable, total
        self.trainable_fraction = trainable / max(total, 1)
        rank_zero_info(f"InstructorModule ({finetune}): {trainable:,} / {total:,} parameters trainable "
                       f"({100 * self.trainable_fraction:.3f}%)")

    def _build_tiny(self, tokenizer: Any) -> tuple[torch.nn.Module, Any]:
        h = self.hparams
        return build_tiny_vlm(tokenizer, image_size=h.image_size, vision_hidden=h.tiny_vision_hidden,
                              vision_layers=h.tiny_vision_layers, text_hidden=h.tiny_text_hidden,
                              text_layers=h.tiny_text_layers)

    def _replace_tiny_tokenizer(self, tokenizer: Any) -> None:
        """Rebuild the (random-init, untrained) tiny VLM around `tokenizer`'s vocabulary."""
        model, self.processor = self._build_tiny(tokenizer)
        self.model = model.train()
        self.trainable_params, self.total_params = count_parameters(model)
        self.trainable_fraction = self.trainable_params / max(self.total_params, 1)

    # --- the text path ----------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        """Before the first step of `fit`: the tiny vocabulary takes the training files' labels
        (vocab_from None), then every training label must round-trip through the tokenizer.

        Lightning calls this after the data module's setup and before restoring a checkpoint or
        building the optimizer, so rebuilding the untrained tiny model here loses nothing."""
        if stage != "fit" or self._trainer is None:
            return
        sets = _instruction_sets(self.trainer.datamodule)
        if not sets:
            return
        answers = answers_by_file(sets)
        # the prompt's task descriptions join too: a multi-task Instructor whose task words were
        # <unk> could not tell its tasks apart ("stack the red cube ..." lost "stack")
        tasks = sorted({str(s["task"]) for ds in sets for s in ds.samples if s.get("task")})
        if self.hparams.model_name_or_path is None and self.hparams.vocab_from is None:
            corpus = default_corpus() + tasks + sorted({a for texts in answers.values() for a in texts})
            tokenizer = build_tiny_tokenizer(corpus)
            if tokenizer.get_vocab() != self.processor.tokenizer.get_vocab():
                self._replace_tiny_tokenizer(tokenizer)
        for task in tasks:
            if lost := unsaid_words(self.processor.tokenizer, task):
                rank_zero_warn(f"InstructorModule: the task description {task!r} reaches the prompt without "
                               f"{', '.join(repr(w) for w in lost)} (not in the tokenizer's vocabulary)")
        n = check_round_trip(self.processor.tokenizer, answers, self.hparams.max_new_tokens)
        rank_zero_info(f"InstructorModule: all {n} distinct training labels round-trip through the tokenizer "
                       f"({len(self.processor.tokenizer)} tokens)")

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # A tiny Instructor's vocabulary is the one it was trained with (saved beside its weights),
        # which may be larger than the one this module was constructed with.
        saved = (checkpoint.get(METADATA_KEY) or {}).get("tokenizer_json")
        if saved and self.hparams.model_name_or_path is None:
            tokenizer = tiny_tokenizer_from_json(saved)
            if tokenizer.get_vocab() != self.processor.tokenizer.get_vocab():
                self._replace_tiny_tokenizer(tokenizer)

    # --- steps ----------------------------------------------------------------------------------
    def _encode(self, batch: dict[str, list[Any]]) -> dict[str, torch.Tensor]:
        # retrieval-augmented training batches carry examples (guides_pl.instructor.retrieval_aug)
        extras = batch.get("extra_context") or [None] * len(batch["task"])
        msgs = [build_messages(task, state, has_image=img is not None, extra_context=extra,
                               style=self.hparams.prompt_style)
                for img, state, task, extra in zip(batch["image"], batch["state"], batch["task"], extras, strict=True)]
        enc = encode_training(self.processor, msgs, batch["image"], batch["answer"], self.hparams.max_length)
        return to_model(enc, self.model)

    def forward(self, **enc: torch.Tensor) -> Any:
        return self.model(**enc)

    def training_step(self, batch: dict[str, list[Any]], batch_idx: int) -> torch.Tensor:
        loss = self.model(**self._encode(batch)).loss
        self.log("train/loss", loss, prog_bar=True, batch_size=len(batch["task"]))
        return loss

    def validation_step(self, batch: dict[str, list[Any]], batch_idx: int) -> None:
        n = len(batch["task"])
        loss = self.model(**self._encode(batch)).loss
        self.log("val/loss", loss, prog_bar=True, batch_size=n)
        if batch_idx < self.hparams.val_generate_batches:
            outs = self.instructor(cache_size=0).generate(batch["image"], batch["state"], batch["task"])
            hits = [float(action_verb(o.next_action) == action_verb(a)) for o, a in zip(outs, batch["next_action"], strict=True)]
            self.log("val/verb_acc", sum(hits) / n, prog_bar=True, batch_size=n)
            # the whole answer too: a right phase verb can hide a lost direction clause (issue 30)
            exact = [float(o.next_action.strip() == a.strip()) for o, a in zip(outs, batch["next_action"], strict=True)]
            self.log("val/exact_acc", sum(exact) / n, prog_bar=True, batch_size=n)
            self.log("val/confidence", sum(o.confidence for o in outs) / n, batch_size=n)

    def on_fit_start(self) -> None:
        # from_pretrained returns a model in eval mode and Lightning keeps module modes as they
        # are: switch the VLM to training (dropout on) like the tiny, freshly built one.
        self.model.train()

    def on_train_start(self) -> None:
        if self.logger is not None:
            self.logger.log_metrics({"trainable_fraction": self.trainable_fraction,
                                     "trainable_params": self.trainable_params, "total_params": self.total_params},
                                    step=0)

    def configure_optimizers(self) -> Any:
        params = [p for p in self.model.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        warm = max(1, self.hparams.warmup_steps)
        total = max(warm + 1, int(self.trainer.estimated_stepping_batches)) if self._trainer is not None else 0

        def factor(step: int) -> float:  # linear warmup, then cosine decay to 10% (or constant)
            if step < warm:
                return (step + 1) / warm
            if self.hparams.lr_schedule == "constant" or not total:
                return 1.0
            progress = min(1.0, (step - warm) / max(1, total - warm))
            return 0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * progress))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # --- export ---------------------------------------------------------------------------------
    def instructor(self, cache_size: int = 4096) -> Instructor:
        """An `Instructor` sharing this module's model and processor."""
        h = self.hparams
        meta = {"base_model": h.model_name_or_path or "tiny", "finetune": h.finetune, "dtype": h.dtype,
                "prompt_style": h.prompt_style}
        return Instructor(self.model, self.processor, max_new_tokens=h.max_new_tokens, cache_size=cache_size, meta=meta)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # The tiny tokenizer is built at init; keep its exact vocabulary with the weights.
        checkpoint[METADATA_KEY] = {"kind": "instructor", "base_model": self.hparams.model_name_or_path or "tiny",
                                   "finetune": self.hparams.finetune,
                                   "tokenizer_json": self.processor.tokenizer.backend_tokenizer.to_str()}

    def on_fit_end(self) -> None:
        if self.hparams.save_dir and self.trainer.is_global_zero:
            path = self.instructor().save_pretrained(self.hparams.save_dir, merge_lora=self.hparams.merge_lora_on_save or None)
            rank_zero_info(f"InstructorModule: saved Instructor to {path}")
            self.model.train()

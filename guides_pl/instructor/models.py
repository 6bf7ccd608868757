"""VLM construction: a tiny offline Llava with its own word-level tokenizer, or a real HF VLM.

The tiny default (`build_tiny_vlm`) is a `LlavaForConditionalGeneration` from configs: a CLIP
vision tower (32×32 or 64×64 images, 8-px patches) and a small Llama, random weights, no
download. Its tokenizer is word-level, built offline from the prompt and label vocabulary with
digits split one by one, so robot-state numbers are readable; any other word maps to `<unk>`.
It is lossless on its corpus: a space is part of the token after it (`▁word`), so "can's",
"end-effector" and "3.5" decode as written, not as "can ' s".
Random weights cannot be adapted by LoRA (there is nothing pre-trained to steer), so the tiny
model is trained fully (`finetune="full"`); LoRA is for real checkpoints (`load_vlm`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from torch import nn

SPECIAL_TOKENS = ("<pad>", "<unk>", "<s>", "</s>", "<image>")
TINY_CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{% if message['role'] == 'user' %}USER : "
    "{% for c in message['content'] %}{% if c['type'] == 'image' %}<image>{% else %}{{ c['text'] }}{% endif %}{% endfor %}"
    "\n{% else %}ASSISTANT : "
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for c in message['content'] %}{{ c['text'] }}{% endfor %}{% endif %}</s>\n"
    "{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}ASSISTANT :{% endif %}"
)
# One piece: a run of letters, one digit or one other character, each with the space before it
# ("▁", as in SentencePiece) when it had one; a space before a space is a piece of its own.
_SPACE = "\u2581"
_PIECE_RE = rf"{_SPACE}?(?:\p{{L}}+|\p{{N}}|[^\p{{L}}\p{{N}}{_SPACE}])|{_SPACE}"


def default_corpus() -> list[str]:
    """Texts whose words make up the tiny tokenizer's vocabulary: the prompts (with every labeler
    template and object name) and every Next Action the kinematic labelers (`kinematic-v1` and
    its direction-naming `kinematic-v1-dir`) can write for every known task. `fit` adds the
    training files' own labels on top (`InstructorModule.setup`)."""
    from guides_pl.instructor.labelers import ACTION_VERBS, OBJECT_SPECS, KinematicLabeler
    from guides_pl.instructor.prompt import (
        EXAMPLES_SENTENCE,
        MOTION_INSTRUCTION,
        OUTPUT_FORMAT,
        SYSTEM_INSTRUCTION,
    )

    texts = [SYSTEM_INSTRUCTION, OUTPUT_FORMAT, EXAMPLES_SENTENCE, MOTION_INSTRUCTION,
             "Task : RGB Observation : Robot State : EEF position x y z ; gripper open closed width ( none )",
             "USER ASSISTANT Condition Next Action Example Retrieved Lift Pick Place pick up place put open the door",
             "translation rotation axis-angle angle dx dy dz m rad unchanged closing opening + -"]
    texts += [" ".join(ACTION_VERBS), " ".join(ACTION_VERBS).title()]
    for spec in OBJECT_SPECS.values():
        texts += KinematicLabeler.action_texts(spec)
        texts.append(f"{spec.name} {spec.target}")
    texts.append("The gripper is open closed and holding in the air at its start position around directly "
                 "above near far from which has been released")
    return texts


def build_tiny_tokenizer(corpus: Iterable[str] | None = None) -> Any:
    """Word-level `PreTrainedTokenizerFast` over `corpus` (default `default_corpus()`).

    Digits are single tokens, every other non-letter character is a token, a letter run is one
    token; the space before a piece belongs to it (`▁the`), so decoding is concatenation and any
    text made of the corpus's pieces comes back character for character (a leading space aside).
    Each word also enters lower-case, capitalized, with and without its space; unknown pieces
    become `<unk>`."""
    from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers

    normalizer = normalizers.Replace(" ", _SPACE)
    pre_tokenizer = pre_tokenizers.Split(Regex(_PIECE_RE), behavior="isolated")
    pieces: set[str] = {str(d) for d in range(10)} | {"\n", _SPACE}
    for text in corpus if corpus is not None else default_corpus():
        pieces.update(p for p, _ in pre_tokenizer.pre_tokenize_str(normalizer.normalize_str(text)))
    words: set[str] = set()
    for p in pieces:
        bare = p[1:] if p.startswith(_SPACE) and len(p) > 1 else p
        for w in {bare, bare.lower(), bare.capitalize()}:
            words.update((w, _SPACE + w))
    vocab = {tok: i for i, tok in enumerate(SPECIAL_TOKENS)}
    for w in sorted(words):
        vocab.setdefault(w, len(vocab))
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tok.normalizer = normalizer
    tok.pre_tokenizer = pre_tokenizer
    # as SentencePiece decodes: "▁" back to a space, the first token's space dropped (a generated
    # answer starts with "▁Condition" after the prompt's "ASSISTANT :")
    tok.decoder = decoders.Metaspace(replacement=_SPACE, prepend_scheme="always", split=False)
    return _wrap(tok)


def tiny_tokenizer_from_json(text: str) -> Any:
    """The tiny tokenizer saved as `tokenizers` JSON (`backend_tokenizer.to_str()`)."""
    from tokenizers import Tokenizer

    return _wrap(Tokenizer.from_str(text))


def _wrap(tok: Any) -> Any:
    from transformers import PreTrainedTokenizerFast

    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token="<pad>",
        unk_token="<unk>",
        bos_token="<s>",
        eos_token="</s>",
        extra_special_tokens={"image_token": "<image>"},
        padding_side="right",
        clean_up_tokenization_spaces=False,  # the decoder already joins pieces as written
    )


def build_tiny_vlm(
    tokenizer: Any | None = None,
    image_size: int = 32,
    patch_size: int = 8,
    vision_hidden: int = 64,
    vision_layers: int = 2,
    text_hidden: int = 128,
    text_layers: int = 2,
    heads: int = 4,
    max_positions: int = 1024,
) -> tuple[nn.Module, Any]:
    """(LlavaForConditionalGeneration, LlavaProcessor) with random weights, built offline.

    Each image becomes (image_size / patch_size)² tokens (16 at 32×32)."""
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
    )

    tokenizer = tokenizer if tokenizer is not None else build_tiny_tokenizer()
    image_processor = CLIPImageProcessor(
        size={"shortest_edge": image_size}, crop_size={"height": image_size, "width": image_size}
    )
    processor = LlavaProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        patch_size=patch_size,
        vision_feature_select_strategy="default",  # drop CLS: (S/p)² tokens per image
        num_additional_image_tokens=1,
        chat_template=TINY_CHAT_TEMPLATE,
    )
    vocab = len(tokenizer)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(
            image_size=image_size, patch_size=patch_size, hidden_size=vision_hidden,
            intermediate_size=4 * vision_hidden, num_hidden_layers=vision_layers, num_attention_heads=heads,
        ),
        text_config=LlamaConfig(
            vocab_size=vocab, hidden_size=text_hidden, intermediate_size=4 * text_hidden,
            num_hidden_layers=text_layers, num_attention_heads=heads, num_key_value_heads=heads,
            max_position_embeddings=max_positions, pad_token_id=tokenizer.pad_token_id,
            bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
        ),
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"),
        vision_feature_select_strategy="default",
        vision_feature_layer=-1,
    )
    model = LlavaForConditionalGeneration(config)
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    return model, processor


def load_vlm(model_name_or_path: str, dtype: str | None = None) -> tuple[nn.Module, Any]:
    """A real HF VLM (Qwen2-VL, SmolVLM/Idefics3, LLaVA, ...) and its processor, from a local
    folder or the HF cache (`HF_HUB_OFFLINE=1` keeps it from downloading)."""
    import torch
    from transformers import AutoModelForImageTextToText, AutoProcessor

    kwargs: dict[str, Any] = {}
    if dtype:
        kwargs["dtype"] = getattr(torch, dtype)
    model = AutoModelForImageTextToText.from_pretrained(model_name_or_path, **kwargs)
    processor = AutoProcessor.from_pretrained(model_name_or_path)
    return model, processor


def language_model_linear_targets(model: nn.Module) -> list[str]:
    """Full names of every nn.Linear inside the language model (not the vision tower, projector
    or lm_head): the default LoRA `target_modules`. The family (`families.py`) says which
    module-name parts mark the language model."""
    from guides_pl.instructor.families import family_of

    prefixes = family_of(model).lm_prefixes
    names = []
    for name, module in model.named_modules():
        parts = name.split(".")
        if isinstance(module, nn.Linear) and any(p in prefixes for p in parts) and "lm_head" not in parts:
            names.append(name)
    if not names:
        raise ValueError(f"{type(model).__name__}: no Linear layers under {prefixes}; pass lora_target_modules")
    return names


def count_parameters(model: nn.Module) -> tuple[int, int]:
    """(trainable, total) parameter counts."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return trainable, total

"""Real VLM families built from their transformers classes, offline: tiny copies and real sizes.

`build_config(family, size)` gives the family's real config class at `"tiny"` (a few layers,
small widths: CPU tests) or at a published size (`"2b"`, `"7b"`: the hyper-parameters of the
Hugging Face release, for counting parameters on the meta device and for GPU memory runs).
`build_processor(family)` gives the family's real processor class: its image processor with the
family's defaults at a small image size, a byte-level BPE tokenizer trained here with the
`tokenizers` library on the Instructor's prompt vocabulary (with the family's special tokens) and
the family's chat template. `save_tiny(family, folder)` writes both with `save_pretrained`, laid
out like a hub download, so `AutoModelForImageTextToText` / `AutoProcessor` load it.

Families: "qwen2-vl" (Qwen2VLForConditionalGeneration, Qwen2VLProcessor) and "idefics3"
(Idefics3ForConditionalGeneration, Idefics3Processor: SmolVLM's architecture). For the Reflector's
LLM, `save_tiny_causal_lm` writes a tiny Qwen2ForCausalLM with the same trained tokenizer and the
Qwen2-Instruct chat template.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

FAMILY_NAMES = ("qwen2-vl", "idefics3")

# Qwen2-VL-*-Instruct's chat template (ChatML; one <|vision_start|><|image_pad|><|vision_end|> per image).
QWEN2_VL_CHAT_TEMPLATE = (
    "{% set image_count = namespace(value=0) %}{% set video_count = namespace(value=0) %}"
    "{% for message in messages %}{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}<|im_end|>\n"
    "{% else %}{% for content in message['content'] %}"
    "{% if content['type'] == 'image' or 'image' in content or 'image_url' in content %}"
    "{% set image_count.value = image_count.value + 1 %}"
    "{% if add_vision_id %}Picture {{ image_count.value }}: {% endif %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'video' or 'video' in content %}"
    "{% set video_count.value = video_count.value + 1 %}"
    "{% if add_vision_id %}Video {{ video_count.value }}: {% endif %}<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in content %}{{ content['text'] }}{% endif %}{% endfor %}<|im_end|>\n"
    "{% endif %}{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
# Qwen2-*-Instruct's (text) chat template: ChatML with a default system turn.
QWEN2_CHAT_TEMPLATE = (
    "{% for message in messages %}{% if loop.first and messages[0]['role'] != 'system' %}"
    "{{ '<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n' }}{% endif %}"
    "{{ '<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n' }}{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)
# SmolVLM-Instruct's (Idefics3) chat template: "User:<image>...<end_of_utterance>\nAssistant:".
IDEFICS3_CHAT_TEMPLATE = (
    "<|im_start|>{% for message in messages %}{{ message['role'] | capitalize }}"
    "{% if message['content'][0]['type'] == 'image' %}{{ ':' }}{% else %}{{ ': ' }}{% endif %}"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %}{{ line['text'] }}"
    "{% elif line['type'] == 'image' %}{{ '<image>' }}{% endif %}{% endfor %}<end_of_utterance>\n"
    "{% endfor %}{% if add_generation_prompt %}{{ 'Assistant:' }}{% endif %}"
)

_QWEN_SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|object_ref_start|>", "<|object_ref_end|>",
                  "<|box_start|>", "<|box_end|>", "<|quad_start|>", "<|quad_end|>", "<|vision_start|>",
                  "<|vision_end|>", "<|vision_pad|>", "<|image_pad|>", "<|video_pad|>"]
_IDEFICS3_SPECIALS = (["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<fake_token_around_image>", "<image>",
                       "<end_of_utterance>", "<global-img>"]
                      + [f"<row_{i}_col_{j}>" for i in range(1, 7) for j in range(1, 7)])

# Published hyper-parameters (config.json of the Hugging Face releases).
_QWEN2_VL_SIZES: dict[str, dict[str, Any]] = {
    "2b": {"text": dict(vocab_size=151936, hidden_size=1536, intermediate_size=8960, num_hidden_layers=28,
                        num_attention_heads=12, num_key_value_heads=2, max_position_embeddings=32768,
                        tie_word_embeddings=True, mrope_section=[16, 24, 24]),
           "vision_hidden": 1536},
    "7b": {"text": dict(vocab_size=152064, hidden_size=3584, intermediate_size=18944, num_hidden_layers=28,
                        num_attention_heads=28, num_key_value_heads=4, max_position_embeddings=32768,
                        tie_word_embeddings=False, mrope_section=[16, 24, 24]),
           "vision_hidden": 3584},
}
_QWEN2_VL_VISION = dict(depth=32, embed_dim=1280, num_heads=16, mlp_ratio=4, patch_size=14, spatial_merge_size=2,
                        temporal_patch_size=2, in_channels=3)


def _family(name: str) -> str:
    key = name.lower().replace("_", "-")
    key = {"qwen2vl": "qwen2-vl", "smolvlm": "idefics3"}.get(key, key)
    if key not in FAMILY_NAMES:
        raise ValueError(f"unknown VLM family {name!r}; expected one of {FAMILY_NAMES}")
    return key


def train_tokenizer(family: str, corpus: Iterable[str] | None = None, vocab_size: int = 2000) -> Any:
    """The family's tokenizer class (Qwen2Tokenizer / GPT2Tokenizer), byte-level BPE trained here
    on `corpus` (default: the Instructor's prompt and label texts) with the family's special tokens.

    Any text encodes (byte fallback through the 256-symbol byte alphabet); words outside the
    corpus just take more tokens."""
    from tokenizers import Regex, Tokenizer, models, normalizers, pre_tokenizers, trainers

    family = _family(family)
    if corpus is None:
        from guides_pl.instructor.models import default_corpus

        corpus = default_corpus()
    tok = Tokenizer(models.BPE())
    if family == "qwen2-vl":
        from transformers import Qwen2Tokenizer as cls
        from transformers.models.qwen2.tokenization_qwen2 import PRETOKENIZE_REGEX

        specials = _QWEN_SPECIALS
        tok.normalizer = normalizers.NFC()
        tok.pre_tokenizer = pre_tokenizers.Sequence([
            pre_tokenizers.Split(Regex(PRETOKENIZE_REGEX), behavior="isolated"),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ])
    else:
        from transformers import GPT2Tokenizer as cls

        specials = _IDEFICS3_SPECIALS
        tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=specials, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(list(corpus), trainer)
    model = json.loads(tok.to_str())["model"]
    vocab, merges = model["vocab"], [tuple(m) for m in model["merges"]]
    if family == "qwen2-vl":  # Qwen2-VL-Instruct: EOS <|im_end|>, pad <|endoftext|>, no BOS
        return cls(vocab=vocab, merges=merges, eos_token="<|im_end|>", pad_token="<|endoftext|>",
                   unk_token=None, extra_special_tokens=specials[1:])
    # SmolVLM-Instruct: <|im_start|> BOS, <end_of_utterance> EOS
    return cls(vocab=vocab, merges=merges, bos_token="<|im_start|>", eos_token="<end_of_utterance>",
               pad_token="<|endoftext|>", unk_token="<|endoftext|>", extra_special_tokens=specials[1:])


def build_processor(family: str, tokenizer: Any | None = None, image_size: int = 32) -> Any:
    """The family's processor: its image processor (family defaults, small images), `tokenizer`
    (default: `train_tokenizer(family)`) and its chat template.

    qwen2-vl: images resized to between 56×56 and `max(56, image_size)`² pixels (14-px patches,
    2×2 merge: 4 image tokens at 56×56). idefics3: image splitting on, tiles of `image_size`
    (the global image plus up to 2×2 tiles), `image_seq_len` (image_size/8)²/4 tokens per tile."""
    family = _family(family)
    tokenizer = tokenizer if tokenizer is not None else train_tokenizer(family)
    if family == "qwen2-vl":
        from transformers import Qwen2VLImageProcessor, Qwen2VLProcessor, Qwen2VLVideoProcessor

        side = max(56, image_size)
        return Qwen2VLProcessor(image_processor=Qwen2VLImageProcessor(min_pixels=56 * 56, max_pixels=side * side),
                                tokenizer=tokenizer, video_processor=Qwen2VLVideoProcessor(),
                                chat_template=QWEN2_VL_CHAT_TEMPLATE)
    from transformers import Idefics3ImageProcessor, Idefics3Processor

    image = Idefics3ImageProcessor(size={"longest_edge": 2 * image_size}, max_image_size={"longest_edge": image_size},
                                   do_image_splitting=True)
    return Idefics3Processor(image_processor=image, tokenizer=tokenizer, image_seq_len=(image_size // 8) ** 2 // 4,
                             chat_template=IDEFICS3_CHAT_TEMPLATE)


def build_config(family: str, size: str = "tiny", tokenizer: Any | None = None, image_size: int = 32) -> Any:
    """The family's config class at `size` ("tiny"; qwen2-vl also "2b", "7b" as published).

    With `tokenizer`, special-token ids and the vocabulary size come from it (tiny copies);
    otherwise a published size keeps its released vocabulary size and token ids."""
    family = _family(family)
    size = size.lower()
    ids = (lambda t: tokenizer.convert_tokens_to_ids(t)) if tokenizer is not None else None
    if family == "qwen2-vl":
        from transformers import Qwen2VLConfig

        if size == "tiny":
            text = dict(vocab_size=len(tokenizer) if tokenizer is not None else 1024, hidden_size=64,
                        intermediate_size=128, num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2,
                        max_position_embeddings=4096, tie_word_embeddings=False, mrope_section=[2, 3, 3])
            vision = dict(_QWEN2_VL_VISION, depth=2, embed_dim=32, num_heads=2, mlp_ratio=2, hidden_size=64)
        elif size in _QWEN2_VL_SIZES:
            spec = _QWEN2_VL_SIZES[size]
            text = dict(spec["text"])
            vision = dict(_QWEN2_VL_VISION, hidden_size=spec["vision_hidden"])
        else:
            raise ValueError(f"qwen2-vl size must be tiny, 2b or 7b, got {size!r}")
        section = text.pop("mrope_section")
        tie = text.pop("tie_word_embeddings")
        text["rope_parameters"] = {"rope_type": "default", "rope_theta": 1000000.0, "mrope_section": section}
        kw: dict[str, Any] = {}
        if ids is not None:
            text.update(bos_token_id=None, eos_token_id=ids("<|im_end|>"), pad_token_id=ids("<|endoftext|>"))
            kw = dict(image_token_id=ids("<|image_pad|>"), video_token_id=ids("<|video_pad|>"),
                      vision_start_token_id=ids("<|vision_start|>"), vision_end_token_id=ids("<|vision_end|>"))
        return Qwen2VLConfig(text_config=text, vision_config=vision, tie_word_embeddings=tie, **kw)
    from transformers import Idefics3Config

    if size != "tiny":
        raise ValueError(f"idefics3: only size 'tiny' is built here, got {size!r}")
    text = dict(model_type="llama", vocab_size=len(tokenizer) if tokenizer is not None else 1024, hidden_size=64,
                intermediate_size=128, num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2,
                max_position_embeddings=4096)
    kw = {}
    if ids is not None:
        text.update(bos_token_id=ids("<|im_start|>"), eos_token_id=ids("<end_of_utterance>"),
                    pad_token_id=ids("<|endoftext|>"))
        kw = dict(image_token_id=ids("<image>"), pad_token_id=ids("<|endoftext|>"))
    vision = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                  image_size=image_size, patch_size=8)
    return Idefics3Config(text_config=text, vision_config=vision, scale_factor=2, tie_word_embeddings=False, **kw)


def build_model(config: Any) -> Any:
    """`AutoModelForImageTextToText.from_config(config)` (random weights)."""
    from transformers import AutoModelForImageTextToText

    return AutoModelForImageTextToText.from_config(config)


def save_tiny(family: str, folder: str | Path, image_size: int = 32, seed: int = 0) -> Path:
    """Build a random-weight tiny copy of `family` and `save_pretrained` model + processor into
    `folder` (config.json, model.safetensors, generation_config.json, tokenizer, processor and
    chat template files), like a hub download. Returns `folder`."""
    import torch

    folder = Path(folder)
    processor = build_processor(family, image_size=image_size)
    tok = processor.tokenizer
    torch.manual_seed(seed)
    model = build_model(build_config(family, "tiny", tokenizer=tok, image_size=image_size))
    # as released: generation stops at the end of the turn, padding uses the pad token
    eos = [tok.eos_token_id] + ([tok.pad_token_id] if tok.pad_token_id not in (None, tok.eos_token_id) else [])
    model.generation_config.eos_token_id = eos
    model.generation_config.pad_token_id = tok.pad_token_id
    model.generation_config.bos_token_id = tok.bos_token_id
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


def save_tiny_causal_lm(folder: str | Path, corpus: Iterable[str] | None = None, seed: int = 0) -> Path:
    """A random-weight tiny Qwen2ForCausalLM (2 layers, width 64) with a Qwen2Tokenizer trained
    here and the Qwen2-Instruct chat template, `save_pretrained` into `folder` like a hub
    download (what `AutoModelForCausalLM` / `AutoTokenizer.from_pretrained` read for a 7B)."""
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    folder = Path(folder)
    tok = train_tokenizer("qwen2-vl", corpus)
    tok.chat_template = QWEN2_CHAT_TEMPLATE
    torch.manual_seed(seed)
    config = Qwen2Config(vocab_size=len(tok), hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                         num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=4096,
                         bos_token_id=None, eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id,
                         tie_word_embeddings=True)
    model = Qwen2ForCausalLM(config)
    model.generation_config.eos_token_id = [tok.eos_token_id, tok.pad_token_id]
    model.generation_config.pad_token_id = tok.pad_token_id
    model.save_pretrained(folder)
    tok.save_pretrained(folder)
    return folder

"""Memory and step time of the Instructor's LoRA fine-tune at real size (Qwen2-VL 2B / 7B).

The architecture is built from the release's published hyper-parameters
(`guides_pl.instructor.family_configs.build_config`), with random weights and no download.
Parameters are counted on the meta device (nothing is allocated). Then:

* with a GPU (`--device cuda`, the default when one is visible): the model is materialized in
  bf16 on the GPU, LoRA is applied as `InstructorModule` applies it (peft, every Linear of the
  language model, r / alpha / dropout from the config), and N AdamW steps run on synthetic batches
  of the config's batch size at the chosen image size; prints peak GPU memory
  (`torch.cuda.max_memory_allocated`), median step time and trainable parameters: MEASURED.
* on CPU: prints the analytic estimate only, labelled ESTIMATE: bf16 weights, fp32 LoRA weights
  + grads + AdamW moments (16 B per LoRA parameter), activations kept for backward (itemized per
  token and layer below; SDPA/flash attention so no s² scores; with gradient checkpointing only
  the layer inputs plus one layer), and
  the logits/loss buffers. The vision tower is frozen and has no LoRA, so autograd keeps none of
  its activations.

Beside it, the same estimator applied to OpenVLA's published LoRA setting (Llama-2-7B +
DINOv2-L/SigLIP-SO400M at 224 px, r = 32 on all Linear layers, batch 16, bf16), whose measured
figure is 1.4% trainable and 59.7 GB on one A100 (Kim et al. 2024): a check of the estimator.

    python benchmarks/instructor_memory.py --family qwen2-vl --size 7b              # estimate (CPU)
    python benchmarks/instructor_memory.py --family qwen2-vl --size 7b --gradient-checkpointing
    python benchmarks/instructor_memory.py --family qwen2-vl --size 2b --steps 10   # GPU: measured
    python benchmarks/instructor_memory.py --family qwen2-vl --size tiny --device cpu --measure --steps 2
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
GB = 1e9


@dataclass
class Tower:
    """A stack of transformer layers, for the activation estimate.

    kind: "llm" (RMSNorm upcast to fp32, rotary q/k, SwiGLU MLP) or "vit" (LayerNorm, fused
    qkv, GELU MLP). tokens: per sample. trainable: holds LoRA (else autograd stores nothing)."""

    name: str
    kind: str
    layers: int
    hidden: int
    ffn: int
    kv_dim: int
    tokens: int
    trainable: bool


def activation_bytes_per_token_layer(t: Tower, lora_dropout: float) -> int:
    """bf16 tensors autograd keeps per token and layer (2 B per element, fp32 norm inputs 4 B).

    llm: attention 12h + 6kv (norm in fp32 4h, norm out 2h, q/k before and after rotary, v,
    attention output); MLP 6h + 8f (norm in/out, gate, up, SiLU(gate), product). LoRA dropout > 0
    adds its output and mask (3 B per input element) for each of the 7 targets (inputs 6h + f).
    vit: attention 12h (LN in/out, fused qkv 6h, output), MLP 4h + 4f (LN in/out, fc1, GELU)."""
    h, f, kv = t.hidden, t.ffn, t.kv_dim
    if not t.trainable:
        return 0
    if t.kind == "llm":
        b = (12 * h + 6 * kv) + (6 * h + 8 * f)
        return b + (3 * (6 * h + f) if lora_dropout > 0 else 0)
    b = 12 * h + 4 * h + 4 * f
    return b + (3 * (4 * h + f) if lora_dropout > 0 else 0)


def estimate(total_params: int, lora_params: int, towers: list[Tower], batch: int, text_tokens: int,
             vocab: int, lora_dropout: float, checkpointing: bool = False) -> dict[str, float]:
    """Peak-memory terms in bytes (bf16 weights, fp32 adapters + AdamW).

    With gradient checkpointing a trainable tower keeps each layer's input (2h B per token) and
    holds one layer's activations at a time while it is recomputed in backward."""
    def tower_bytes(t: Tower) -> int:
        per_layer = activation_bytes_per_token_layer(t, lora_dropout)
        if checkpointing and t.trainable:
            return batch * t.tokens * (t.layers * 2 * t.hidden + per_layer)
        return batch * t.tokens * t.layers * per_layer

    acts = {t.name: tower_bytes(t) for t in towers}
    # logits (bf16) for every position, upcast to fp32 for the loss, fp32 log-softmax kept for backward
    logits = batch * text_tokens * vocab * (2 + 4 + 4)
    return {"weights (bf16)": 2 * total_params, "LoRA weights+grads+AdamW (fp32)": 16 * lora_params,
            **{f"activations: {k}": v for k, v in acts.items()}, "logits + loss": logits}


def meta_counts(config: object, r: int, targets_fn) -> tuple[int, int, int]:
    """(total params, LoRA params for rank r on `targets_fn(model)`, number of targets), on meta."""
    import torch
    from torch import nn
    from transformers import AutoModelForImageTextToText

    with torch.device("meta"):
        model = AutoModelForImageTextToText.from_config(config)
    total = sum(p.numel() for p in model.parameters())
    mods = dict(model.named_modules())
    names = targets_fn(model)
    lora = sum(r * (mods[n].in_features + mods[n].out_features) for n in names if isinstance(mods[n], nn.Linear))
    return total, lora, len(names)


def prompt_tokens(style: str = "full") -> int:
    """Text tokens of one training sample (prompt + answer + chat-template framing), counted as
    Qwen2 pre-tokenizer pieces: one token per common English word and per digit in a 151k vocab."""
    import numpy as np

    from guides_pl.instructor.prompt import build_prompt_text, format_answer

    before, after = build_prompt_text("Lift the cube.", {"robot0_eef_pos": np.array([0.12, -0.03, 1.01]),
                                                         "robot0_gripper_qpos": np.array([0.04, -0.04])}, style=style)
    answer = format_answer("The gripper is open and far from the cube.", "Approach the cube with the gripper open.")
    # the ChatML framing of family_configs.QWEN2_VL_CHAT_TEMPLATE around one user and one assistant turn
    framing = "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n<|im_start|>user\n<|im_end|>\n" \
              "<|im_start|>assistant\n<|im_end|>"
    pieces = re.findall(r"<\|[a-z_]+\|>|'s|'t|'re|'ve|'m|'ll|'d|[^\r\n\w]?[^\W\d_]+|\d| ?[^\s\w]+[\r\n]*|\s*[\r\n]+|\s+",
                        framing + before + after + answer)
    return len(pieces) + 2  # + <|vision_start|>, <|vision_end|>


def qwen_image_tokens(image_size: int) -> tuple[int, int]:
    """(patches, tokens) per image for Qwen2-VL's processor defaults (14 px, 2×2 merge)."""
    side = max(56, round(image_size / 28) * 28)
    patches = (side // 14) ** 2
    return patches, patches // 4


def _config_values(path: Path) -> dict:
    import yaml

    cfg = yaml.safe_load(path.read_text())
    m, d, t = cfg["model"]["init_args"], cfg["data"]["init_args"], cfg.get("trainer", {})
    return {"r": int(m.get("lora_r", 8)), "alpha": int(m.get("lora_alpha", 16)),
            "dropout": float(m.get("lora_dropout", 0.05)), "batch": int(d.get("batch_size", 8)),
            "dtype": m.get("dtype"), "precision": t.get("precision"), "prompt_style": m.get("prompt_style", "full"),
            "checkpointing": bool(m.get("gradient_checkpointing", False))}


def _print_table(title: str, terms: dict[str, float], measured: float | None = None) -> None:
    print(f"\n{title}")
    for k, v in terms.items():
        print(f"  {k:<42} {v / GB:8.2f} GB")
    print(f"  {'total (ESTIMATE)':<42} {sum(terms.values()) / GB:8.2f} GB"
          + (f"    measured: {measured:.1f} GB" if measured is not None else ""))


def openvla_estimate() -> tuple[dict[str, float], float, int, int]:
    """The estimator on OpenVLA's LoRA setting: (terms, trainable %, total, LoRA params).

    Assumed setting: OpenVLA's fine-tuning defaults as published (batch 16, 224 px, bf16, LoRA
    r = 32 on every Linear layer incl. the vision backbones and projector, dropout 0, no gradient
    checkpointing); sequence 256 patch tokens + ~30 text/action tokens."""
    import torch
    from torch import nn
    from transformers import (
        Dinov2Config,
        Dinov2Model,
        LlamaConfig,
        LlamaForCausalLM,
        SiglipVisionConfig,
        SiglipVisionModel,
    )

    r = 32
    with torch.device("meta"):
        llm = LlamaForCausalLM(LlamaConfig(vocab_size=32064, hidden_size=4096, intermediate_size=11008,
                                           num_hidden_layers=32, num_attention_heads=32, num_key_value_heads=32))
        dino = Dinov2Model(Dinov2Config(hidden_size=1024, num_hidden_layers=24, num_attention_heads=16,
                                        image_size=224, patch_size=14))
        siglip = SiglipVisionModel(SiglipVisionConfig(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27,
                                                      num_attention_heads=16, image_size=224, patch_size=14))
        projector = nn.Sequential(nn.Linear(2176, 8704), nn.GELU(), nn.Linear(8704, 4096), nn.GELU(), nn.Linear(4096, 4096))
    total = lora = 0
    for part in (llm, dino, siglip, projector):
        total += sum(p.numel() for p in part.parameters())
        lora += sum(r * (m.in_features + m.out_features) for n, m in part.named_modules()
                    if isinstance(m, nn.Linear) and not n.endswith("lm_head"))
    towers = [Tower("Llama-2-7B", "llm", 32, 4096, 11008, 4096, 256 + 30, True),
              Tower("DINOv2 ViT-L/14", "vit", 24, 1024, 4096, 1024, 261, True),
              Tower("SigLIP SO400M/14", "vit", 27, 1152, 4304, 1152, 256, True)]
    terms = estimate(total, lora, towers, batch=16, text_tokens=256 + 30, vocab=32064, lora_dropout=0.0)
    return terms, 100 * lora / total, total, lora


def measure(config: object, args: argparse.Namespace, vals: dict, text_tokens: int) -> dict[str, float]:
    """N LoRA steps on `args.device` with synthetic batches: peak memory, median step, params."""
    import numpy as np
    import torch
    from peft import LoraConfig, get_peft_model
    from transformers import AutoModelForImageTextToText, Qwen2VLImageProcessor

    from guides_pl.instructor.models import language_model_linear_targets

    dev = torch.device(args.device)
    dtype = torch.bfloat16 if (vals["dtype"] or "bfloat16") == "bfloat16" else torch.float32
    torch.manual_seed(0)
    with dev:
        model = AutoModelForImageTextToText.from_config(config, dtype=dtype)
    if vals["checkpointing"]:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    model = get_peft_model(model, LoraConfig(r=vals["r"], lora_alpha=vals["alpha"], lora_dropout=vals["dropout"],
                                             target_modules=language_model_linear_targets(model), bias="none"))
    model.train()
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in model.parameters())
    b = vals["batch"]
    side = max(56, round(args.image_size / 28) * 28)
    images = [np.random.default_rng(i).integers(0, 255, (side, side, 3), dtype=np.uint8) for i in range(b)]
    pix = Qwen2VLImageProcessor(min_pixels=56 * 56, max_pixels=side * side)(images=images, return_tensors="pt")
    n_img = int(pix["image_grid_thw"][0].prod()) // 4
    c = config
    vocab = c.text_config.vocab_size
    text = torch.randint(0, min(vocab, 150000), (b, text_tokens))
    special = torch.tensor([c.image_token_id, c.video_token_id, c.vision_start_token_id, c.vision_end_token_id])
    text[torch.isin(text, special)] = int(next(i for i in range(vocab) if i not in special.tolist()))
    image = torch.tensor([c.vision_start_token_id] + [c.image_token_id] * n_img + [c.vision_end_token_id])
    ids = torch.cat([text[:, :8], image.expand(b, -1), text[:, 8:]], 1)
    labels = ids.clone()
    labels[:, : 8 + len(image) + text_tokens // 2] = -100  # loss on the answer part only
    batch = {"input_ids": ids, "attention_mask": torch.ones_like(ids), "labels": labels,
             "mm_token_type_ids": (ids == c.image_token_id).long(),  # as the processor marks image tokens
             "pixel_values": pix["pixel_values"].to(dtype), "image_grid_thw": pix["image_grid_thw"]}
    batch = {k: v.to(dev) for k, v in batch.items()}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            loss = model(**batch).loss
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    peak = torch.cuda.max_memory_allocated() / GB if dev.type == "cuda" else float("nan")
    return {"trainable": trainable, "total": total, "peak_gb": peak, "step_s": float(np.median(times[1:] or times)),
            "loss": loss.item(), "image_tokens": n_img, "seq": ids.shape[1]}


def main(argv: list[str] | None = None) -> int:
    import torch

    from guides_pl.instructor.family_configs import build_config
    from guides_pl.instructor.models import language_model_linear_targets

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", default="qwen2-vl", choices=["qwen2-vl"])
    p.add_argument("--size", default="2b", choices=["tiny", "2b", "7b"])
    p.add_argument("--config", default=str(ROOT / "configs/instructor/lora_qwen2vl.yaml"))
    p.add_argument("--image-size", type=int, default=84, help="camera side in px (robomimic agentview: 84)")
    p.add_argument("--batch-size", type=int, default=None, help="override the config's data batch_size")
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--measure", action="store_true", help="run the steps even on CPU (tiny sizes)")
    p.add_argument("--gradient-checkpointing", action="store_true", help="as if the config enabled it")
    args = p.parse_args(argv)

    vals = _config_values(Path(args.config))
    if args.batch_size:
        vals["batch"] = args.batch_size
    vals["checkpointing"] |= args.gradient_checkpointing
    tok = None
    if args.size == "tiny":  # a tiny copy takes its vocabulary and token ids from a trained-here tokenizer
        from guides_pl.instructor.family_configs import train_tokenizer

        tok = train_tokenizer(args.family)
    config = build_config(args.family, args.size, tokenizer=tok)
    tc, vc = config.text_config, config.vision_config
    total, lora, n_targets = meta_counts(config, vals["r"], language_model_linear_targets)
    patches, img_tokens = qwen_image_tokens(args.image_size)
    text = prompt_tokens(vals["prompt_style"])
    seq = text + img_tokens
    print(f"{args.family} {args.size}: {total / 1e9:.3f} B parameters (counted on the meta device); LoRA r={vals['r']} "
          f"on {n_targets} Linear layers of the language model: {lora / 1e6:.2f} M trainable "
          f"({100 * lora / total:.3f}%)")
    print(f"setting ({args.config}): batch {vals['batch']}, weights {vals['dtype']}, precision {vals['precision']}, "
          f"lora_dropout {vals['dropout']}, gradient checkpointing {'on' if vals['checkpointing'] else 'off'}, image {args.image_size} px -> {patches} patches, {img_tokens} image tokens; "
          f"text {text} tokens ({vals['prompt_style']} prompt + answer), sequence {seq}")
    kv = tc.num_key_value_heads * (tc.hidden_size // tc.num_attention_heads)
    towers = [Tower("language model", "llm", tc.num_hidden_layers, tc.hidden_size, tc.intermediate_size, kv, seq, True),
              Tower("vision tower (frozen, no LoRA)", "vit", vc.depth, vc.embed_dim, vc.embed_dim * vc.mlp_ratio,
                    vc.embed_dim, patches, False)]
    terms = estimate(total, lora, towers, vals["batch"], seq, tc.vocab_size, vals["dropout"], vals["checkpointing"])
    _print_table(f"ESTIMATE (analytic, not measured): {args.family} {args.size} LoRA fine-tune, peak memory", terms)
    ov_terms, ov_pct, ov_total, ov_lora = openvla_estimate()
    print("\nanchor: OpenVLA LoRA r=32 on 7B (Kim et al. 2024): 1.4% trainable, 59.7 GB on one A100 (measured there)")
    print(f"  this estimator on that setting: {ov_total / 1e9:.2f} B parameters, {ov_lora / 1e6:.1f} M LoRA "
          f"({ov_pct:.2f}% trainable)")
    _print_table("ESTIMATE for OpenVLA's setting (batch 16, 224 px, bf16, all-linear LoRA r=32, dropout 0)", ov_terms,
                 measured=59.7)

    if args.device.startswith("cuda") or args.measure:
        if not args.device.startswith("cuda") and args.size != "tiny":
            print("\n--measure on CPU runs only --size tiny (real sizes would allocate their full weights)")
            return 0
        r = measure(config, args, vals, text)
        label = "MEASURED" if args.device.startswith("cuda") else "MEASURED on CPU (peak memory not tracked)"
        name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
        print(f"\n{label} on {name}: {args.steps} LoRA steps, batch {vals['batch']}, sequence {r['seq']} "
              f"({r['image_tokens']} image tokens)")
        print(f"  trainable {r['trainable']:,} / {r['total']:,} ({100 * r['trainable'] / r['total']:.3f}%), "
              f"peak memory {r['peak_gb']:.2f} GB, median step {r['step_s']:.3f} s, last loss {r['loss']:.3f}")
    else:
        print("\nno GPU: the figures above are estimates; run with a GPU to measure")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

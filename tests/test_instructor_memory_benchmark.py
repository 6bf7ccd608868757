"""benchmarks/instructor_memory.py: parameter counts on the meta device, the estimate's terms,
and the LoRA step loop (run here on the tiny copy; on a GPU it runs at 2B / 7B)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from guides_pl.instructor.family_configs import build_config, build_model, train_tokenizer
from guides_pl.instructor.models import language_model_linear_targets

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("instructor_memory", ROOT / "benchmarks" / "instructor_memory.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["instructor_memory"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_meta_counts_match_peft_on_a_materialized_tiny_copy(bench) -> None:
    from peft import LoraConfig, get_peft_model

    config = build_config("qwen2-vl", "tiny", tokenizer=train_tokenizer("qwen2-vl"))
    total, lora, n = bench.meta_counts(config, 16, language_model_linear_targets)
    model = build_model(config)
    assert total == sum(p.numel() for p in model.parameters())
    peft_model = get_peft_model(model, LoraConfig(r=16, target_modules=language_model_linear_targets(model)))
    assert lora == sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    assert n == 2 * 7  # 2 layers × (q, k, v, o, gate, up, down)


def test_published_sizes_count_without_allocating(bench) -> None:
    total, lora, n = bench.meta_counts(build_config("qwen2-vl", "7b"), 16, language_model_linear_targets)
    assert 8.28e9 < total < 8.30e9 and n == 28 * 7  # Qwen2-VL-7B: 8.29 B parameters
    assert lora == 16 * 28 * ((3584 + 3584) * 2 + (3584 + 512) * 2 + (3584 + 18944) * 3)
    total2, _, _ = bench.meta_counts(build_config("qwen2-vl", "2b"), 16, language_model_linear_targets)
    assert 2.2e9 < total2 < 2.22e9  # Qwen2-VL-2B: 2.21 B (tied embeddings)


def test_estimate_terms(bench) -> None:
    t = bench.Tower("lm", "llm", layers=2, hidden=8, ffn=16, kv_dim=4, tokens=10, trainable=True)
    frozen = bench.Tower("vit", "vit", layers=2, hidden=8, ffn=16, kv_dim=8, tokens=10, trainable=False)
    terms = bench.estimate(100, 10, [t, frozen], batch=3, text_tokens=10, vocab=50, lora_dropout=0.0)
    assert terms["weights (bf16)"] == 200 and terms["LoRA weights+grads+AdamW (fp32)"] == 160
    assert terms["activations: lm"] == 3 * 10 * 2 * (12 * 8 + 6 * 4 + 6 * 8 + 8 * 16)
    assert terms["activations: vit"] == 0 and terms["logits + loss"] == 3 * 10 * 50 * 10
    with_dropout = bench.estimate(100, 10, [t], 3, 10, 50, lora_dropout=0.05)["activations: lm"]
    assert with_dropout - terms["activations: lm"] == 3 * 10 * 2 * 3 * (6 * 8 + 16)
    ckpt = bench.estimate(100, 10, [t, frozen], 3, 10, 50, lora_dropout=0.0, checkpointing=True)
    per_layer = 12 * 8 + 6 * 4 + 6 * 8 + 8 * 16
    assert ckpt["activations: lm"] == 3 * 10 * (2 * 2 * 8 + per_layer) and ckpt["activations: vit"] == 0


def test_cpu_run_prints_the_estimate_labelled_and_the_openvla_anchor(bench, capsys) -> None:
    assert bench.main(["--size", "tiny", "--device", "cpu", "--measure", "--steps", "2", "--batch-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "ESTIMATE (analytic, not measured)" in out and "59.7 GB" in out and "1.4% trainable" in out
    assert "MEASURED on CPU (peak memory not tracked)" in out and "trainable 32,768 /" in out

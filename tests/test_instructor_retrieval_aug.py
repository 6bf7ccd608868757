"""Retrieval-augmented Instructor fine-tuning on real collected Lift demos (labeled with
directions): examples come from other demos only, the kinds keep their meaning, the configured
share holds, and the prompts reach the tiny model (every word known) and a LoRA-wrapped tiny
Qwen2-VL through the same prompt builder."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from guides_pl.instructor.dataset import InstructionDataset, InstructorDataModule, collate_instructions
from guides_pl.instructor.labelers import action_verb
from guides_pl.instructor.module import InstructorModule
from guides_pl.instructor.prompt import EXAMPLES_SENTENCE, build_messages, prompt_as_text
from guides_pl.instructor.retrieval_aug import ExamplePool, RetrievalAugmentation, RetrievalAugmentedDataset


@pytest.fixture(scope="module")
def labeled(lift_hdf5_images_dir_labeled: Path) -> Path:
    return lift_hdf5_images_dir_labeled


@pytest.fixture(scope="module")
def samples(labeled: Path) -> list[dict]:
    return InstructionDataset(labeled, image_key="agentview_image").samples


def test_pool_examples_come_from_other_demos_and_keep_their_kind(samples: list[dict]) -> None:
    pool = ExamplePool(samples)
    own = {(s["condition"], s["next_action"]) for s in samples if s["demo"] == "demo_0"}
    other = {(s["condition"], s["next_action"]) for s in samples if s["demo"] != "demo_0"}
    only_own = own - other
    assert only_own, "the two demos should have some pairs of their own"
    rng = np.random.default_rng(0)
    n_right = 0
    for s in samples:
        if s["demo"] != "demo_0":
            continue
        verb = action_verb(s["next_action"])
        for kind in ("right", "wrong", "irrelevant"):
            ex = pool.examples(kind, s["condition"], s["next_action"], s["task"], 3, (s["file"], s["demo"]), rng)
            assert not set(ex) & only_own  # never the frame's own episode
            assert len(ex) <= 3
            verbs = [action_verb(a) for _, a in ex]
            assert all(v == verb for v in verbs) if kind == "right" else all(v != verb for v in verbs)
            n_right += kind == "right" and bool(ex)
    assert n_right > 0.5 * sum(s["demo"] == "demo_0" for s in samples)
    with pytest.raises(ValueError, match="example kind"):
        pool.examples("odd", "", "Lift the cube.", "", 1, None)


def test_share_and_rates_hold_and_draws_are_reproducible(samples: list[dict]) -> None:
    aug = RetrievalAugmentation(share=0.6, k=2, wrong_rate=0.2, irrelevant_rate=0.1, seed=3)
    ds = RetrievalAugmentedDataset(samples, ExamplePool(samples), aug)
    kinds = [ds[i % len(ds)]["retrieval"] for i in range(4000)]
    share = np.mean([k != "none" for k in kinds])
    assert 0.5 < share < 0.65  # a few frames have no example of the kind drawn
    aug_kinds = [k for k in kinds if k != "none"]
    assert 0.14 < aug_kinds.count("wrong") / len(aug_kinds) < 0.26
    assert 0.05 < aug_kinds.count("irrelevant") / len(aug_kinds) < 0.15
    fresh = [RetrievalAugmentedDataset(samples, ExamplePool(samples), aug) for _ in range(2)]
    assert [fresh[0][i]["extra_context"] for i in range(20)] == [fresh[1][i]["extra_context"] for i in range(20)]
    assert [fresh[0][i]["extra_context"] for i in range(20)] != [fresh[0][i]["extra_context"] for i in range(20)]
    assert samples[0].get("extra_context") is None  # the base samples are not modified
    for bad, match in (({"share": 1.5}, "share"), ({"wrong_rate": 0.7, "irrelevant_rate": 0.5}, "<= 1"),
                       ({"k": 0}, "retrieval_k")):
        with pytest.raises(ValueError, match=match):
            RetrievalAugmentation(**bad)


def test_tiny_fit_trains_on_augmented_prompts_with_known_words(labeled: Path, tmp_path: Path) -> None:
    dm = InstructorDataModule(str(labeled), batch_size=8, stride=3, train_demos=["demo_0", "demo_1"], val_demos=[],
                              retrieval_share=0.7, retrieval_k=2)
    module = InstructorModule(image_size=32, tiny_text_hidden=32, tiny_text_layers=1, tiny_vision_hidden=32,
                              tiny_vision_layers=1, prompt_style="compact", max_new_tokens=40, warmup_steps=1)
    trainer = pl.Trainer(accelerator="cpu", max_steps=2, logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, default_root_dir=str(tmp_path))
    trainer.fit(module, dm)  # the round-trip check of every label ran in setup
    assert isinstance(dm.train_set, RetrievalAugmentedDataset)
    batch = collate_instructions([dm.train_set[i] for i in range(len(dm.train_set))])
    with_examples = [c for c in batch["extra_context"] if c]
    assert len(with_examples) > 0.4 * len(batch["task"])
    tok = module.processor.tokenizer
    for ctx in with_examples:  # every word of an example is in the tiny vocabulary
        assert tok.unk_token_id not in tok(ctx, add_special_tokens=False).input_ids
    enc_plain = module._encode({**batch, "extra_context": [None] * len(batch["task"])})
    enc_aug = module._encode(batch)
    assert enc_aug["input_ids"].shape[1] > enc_plain["input_ids"].shape[1]  # the examples are in the prompt
    text = tok.decode(enc_aug["input_ids"][[i for i, c in enumerate(batch["extra_context"]) if c][0]])
    assert "Retrieved Example 1" in text and ("re - evaluate" in text or "re-evaluate" in text)


def test_lora_path_reads_the_same_augmented_prompt(labeled: Path, tmp_path: Path) -> None:
    from guides_pl.instructor.family_configs import save_tiny

    folder = save_tiny("qwen2-vl", tmp_path / "qwen2-vl")
    module = InstructorModule(model_name_or_path=str(folder), finetune="lora", lora_r=4, prompt_style="compact")
    samples = InstructionDataset(labeled, image_key="agentview_image", stride=5).samples
    ds = RetrievalAugmentedDataset(samples, ExamplePool(samples), RetrievalAugmentation(share=1.0, k=2))
    batch = collate_instructions([ds[i] for i in range(4)])
    assert all(batch["extra_context"])
    enc = module._encode(batch)
    text = module.processor.tokenizer.decode(enc["input_ids"][0])
    ctx = batch["extra_context"][0]
    assert EXAMPLES_SENTENCE in text and ctx.splitlines()[0] in text
    want = prompt_as_text(build_messages(batch["task"][0], batch["state"][0], extra_context=ctx, style="compact"),
                          image_marker="")
    assert want.split("\n")[-1] in text  # the builder's last example line, verbatim
    loss = module.model(**enc).loss
    loss.backward()
    grads = [p.grad for n, p in module.model.named_parameters() if "lora" in n and p.requires_grad]
    assert grads and any(g is not None and torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)

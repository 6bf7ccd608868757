"""Tiny copies of real VLM families (Qwen2-VL, Idefics3/SmolVLM), saved like a hub download, run
through the real Instructor path: LoRA fit from configs/instructor/lora_qwen2vl.yaml, generation
with the family's chat template and image tokens, parsing, confidence, `label --local-model`."""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from test_instructor_labelers import _scripted_lift, _write_hdf5  # noqa: E402

from guides_pl.instructor.dataset import InstructionDataset, collate_instructions  # noqa: E402
from guides_pl.instructor.families import family_of, stop_token_ids, to_model  # noqa: E402
from guides_pl.instructor.family_configs import save_tiny  # noqa: E402
from guides_pl.instructor.inference import Instructor  # noqa: E402
from guides_pl.instructor.label_cli import main as label_main  # noqa: E402
from guides_pl.instructor.module import InstructorModule  # noqa: E402
from guides_pl.instructor.parser import next_action_span  # noqa: E402
from guides_pl.instructor.processing import IGNORE_INDEX, encode_prompts  # noqa: E402
from guides_pl.instructor.prompt import build_messages  # noqa: E402

ROOT = Path(__file__).parents[1]
FAMILIES = ["qwen2-vl", "idefics3"]
EXPECTED = {  # what AutoModelForImageTextToText / AutoProcessor must load from the folder
    "qwen2-vl": ("Qwen2VLForConditionalGeneration", "Qwen2VLProcessor", "Qwen2Tokenizer", "<|im_end|>"),
    "idefics3": ("Idefics3ForConditionalGeneration", "Idefics3Processor", "GPT2Tokenizer", "<end_of_utterance>"),
}


@pytest.fixture(scope="session")
def family_dir(tmp_path_factory: pytest.TempPathFactory):
    """family -> folder with the saved tiny copy; each family is built once per test session."""
    root = tmp_path_factory.mktemp("tiny_families")
    built: dict[str, Path] = {}

    def get(family: str) -> Path:
        if family not in built:
            built[family] = save_tiny(family, root / family)
        return built[family]

    return get


@pytest.fixture(scope="module")
def labeled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    obs, _ = _scripted_lift(n_approach=8, n_descend=6, n_grasp=5, n_lift=8)
    rng = np.random.default_rng(0)
    obs["agentview_image"] = rng.integers(0, 255, (len(obs["robot0_eef_pos"]), 32, 32, 3), dtype=np.uint8)
    path = _write_hdf5(tmp_path_factory.mktemp("real_fam") / "lab.hdf5", [obs, obs])
    assert label_main(["--data", str(path), "--labeler", "kinematic"]) == 0
    return path


def _batch(path: Path, idx: list[int]) -> dict:
    ds = InstructionDataset(path, demos=["demo_0"], image_key="agentview_image")
    return collate_instructions([ds[i] for i in idx])


@pytest.mark.parametrize("family", FAMILIES)
def test_tiny_copy_loads_like_a_hub_download(family: str, family_dir) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    folder = family_dir(family)
    for name in ("config.json", "model.safetensors", "generation_config.json", "tokenizer.json",
                 "tokenizer_config.json", "processor_config.json", "chat_template.jinja"):
        assert (folder / name).is_file(), name
    model = AutoModelForImageTextToText.from_pretrained(folder)
    proc = AutoProcessor.from_pretrained(folder)
    model_cls, proc_cls, tok_cls, end = EXPECTED[family]
    assert (type(model).__name__, type(proc).__name__, type(proc.tokenizer).__name__) == (model_cls, proc_cls, tok_cls)
    assert family_of(model).end_of_turn == (end,)
    assert proc.tokenizer.convert_tokens_to_ids(end) in stop_token_ids(model, proc.tokenizer)
    # the trained-here BPE covers any text (byte alphabet) and round-trips it
    text = "Next Action: lift the cube 0.12 m ☃ zebra"
    assert proc.tokenizer.decode(proc.tokenizer(text).input_ids) == text
    img = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    msgs = [build_messages("Lift the cube.", {"robot0_eef_pos": np.zeros(3), "robot0_gripper_qpos": np.zeros(2)}),
            build_messages("Lift the cube.", {"robot0_eef_pos": np.ones(3), "robot0_gripper_qpos": np.ones(2)})]
    batch = encode_prompts(proc, msgs, [img, img])
    image_id = model.config.image_token_id
    n_image = (batch["input_ids"] == image_id).sum(dim=1)
    if family == "qwen2-vl":  # 56×56 → 4×4 patches of 14 px, merged 2×2: 4 tokens; patches concatenated
        assert batch["image_grid_thw"].tolist() == [[1, 4, 4]] * 2 and tuple(batch["pixel_values"].shape) == (32, 1176)
        assert n_image.tolist() == [4, 4] and "mm_token_type_ids" in batch
    else:  # 2×2 tiles + the global image, 4 tokens each; per-sample pixel_values
        assert tuple(batch["pixel_values"].shape) == (2, 5, 3, 32, 32) and n_image.tolist() == [20, 20]
    assert (batch["attention_mask"][:, -1] == 1).all()  # left-padded for generation
    with torch.no_grad():
        out = model(**to_model(batch, model))
    assert out.logits.shape[:2] == batch["input_ids"].shape
    plain = Instructor.from_pretrained(folder)  # a plain HF folder is an Instructor as it is
    assert plain.meta["finetune"] == "none" and type(plain.model).__name__ == model_cls


@pytest.mark.parametrize("family", FAMILIES)
def test_training_text_is_the_family_chat_template(family: str, family_dir, labeled: Path) -> None:
    """The answer is trained as the template's assistant turn: no stray space after the
    generation prompt (Qwen2-VL), closed by the family's end-of-turn token, prompt unsupervised."""
    m = InstructorModule(model_name_or_path=str(family_dir(family)), finetune="full", prompt_style="compact")
    b = _batch(labeled, [0, 20])
    enc = m._encode(b)
    tok = m.processor.tokenizer
    end = EXPECTED[family][3]
    for i in range(2):
        msgs = build_messages(b["task"][i], b["state"][i], style="compact")
        conv = msgs + [{"role": "assistant", "content": [{"type": "text", "text": b["answer"][i]}]}]
        expected = rendered = m.processor.apply_chat_template(conv, tokenize=False).rstrip()
        ids = enc["input_ids"][i][enc["attention_mask"][i] == 1]
        text = tok.decode(ids)
        image = m.processor.image_token
        # the processor expanded the one image placeholder; collapse the run to compare texts
        while image * 2 in text:
            text = text.replace(image * 2, image)
        if family == "idefics3":
            expected = expected.replace("<image>", "")  # tiles, tags and image tokens stand in its place
            text = text.split("<fake_token_around_image>")[0] + text.split("<fake_token_around_image>")[-1]
        assert text == expected
        # supervised: exactly what the template writes after its generation prompt
        prompt = m.processor.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True)
        lab = enc["labels"][i]
        sup = tok.decode(lab[lab != IGNORE_INDEX])
        assert sup == rendered[len(prompt):] and sup.lstrip() == b["answer"][i] + end


@pytest.mark.parametrize("family", FAMILIES)
def test_lora_targets_the_language_model_only(family: str, family_dir, labeled: Path) -> None:
    m = InstructorModule(model_name_or_path=str(family_dir(family)), finetune="lora", lora_r=4, lora_alpha=8,
                         prompt_style="compact", dtype="bfloat16")
    names = [n for n, p in m.model.named_parameters() if p.requires_grad]
    assert names and all("lora_" in n for n in names)
    lm = "language_model" if family == "qwen2-vl" else "text_model"
    assert all(f".{lm}." in n for n in names)
    assert 0.0 < m.trainable_fraction < 0.5
    # a bf16 base gets bf16 pixels (the vision tower's convolution needs the same dtype), no autocast
    enc = m._encode(_batch(labeled, [0, 20]))
    assert enc["pixel_values"].dtype == torch.bfloat16 and enc["input_ids"].dtype == torch.long
    loss = m.model(**enc).loss
    loss.backward()
    assert torch.isfinite(loss) and all(p.grad is not None for n, p in m.model.named_parameters() if p.requires_grad)


def _overfit(family: str, folder: Path, labeled: Path, max_steps: int = 200) -> tuple[InstructorModule, dict]:
    """Full fine-tune until memorized (loss < 0.02): two Instructor prompts (compact style) and
    the stage-1 labeling prompt (full style, with δM^t) of demo_0's first step."""
    from guides_pl.instructor.demo_io import iter_demos, read_labels
    from guides_pl.instructor.processing import encode_training
    from guides_pl.instructor.prompt import format_answer
    from guides_pl.instructor.vlm_labeler import VLMLabeler

    torch.manual_seed(0)
    m = InstructorModule(model_name_or_path=str(folder), finetune="full", prompt_style="compact", max_new_tokens=40)
    b = _batch(labeled, [0, 24])  # approach / lift
    demo = next(iter_demos(labeled, image_key="agentview_image", demos=["demo_0"]))
    cond, act, _ = read_labels(labeled, "demo_0")
    msgs = [build_messages(t, st, style="compact") for t, st in zip(b["task"], b["state"], strict=True)]
    msgs.append(VLMLabeler(backend=None).messages_for(demo, [0])[0])
    enc = to_model(encode_training(m.processor, msgs, [*b["image"], demo.images[0]],
                                   [*b["answer"], format_answer(cond[0], act[0])]), m.model)
    opt = torch.optim.AdamW(m.model.parameters(), lr=1e-2)
    m.model.train()
    for _ in range(max_steps):
        loss = m.model(**enc).loss
        if loss.item() < 0.02:
            break
        loss.backward()
        opt.step()
        opt.zero_grad()
    assert loss.item() < 0.02, loss.item()
    b["label_answer"] = (cond[0], act[0])
    return m, b


@pytest.mark.slow
@pytest.mark.parametrize("family", FAMILIES)
def test_generate_parses_and_confidence_is_from_the_logits(family: str, family_dir, labeled: Path,
                                                           tmp_path: Path) -> None:
    m, b = _overfit(family, family_dir(family), labeled)
    ins = m.instructor(cache_size=0)
    outs = ins.generate(b["image"], b["state"], b["task"])  # one batch: left-padded prompts
    for o, ans, act in zip(outs, b["answer"], b["next_action"], strict=True):
        assert o.parsed and o.raw.strip() == ans and o.next_action == act  # Idefics3: "Assistant: " + answer
    # batched (padded) generation answers like one query at a time
    single = [ins.generate([b["image"][i]], [b["state"][i]], [b["task"][i]])[0] for i in range(2)]
    assert [s.raw for s in single] == [o.raw for o in outs]
    np.testing.assert_allclose([s.confidence for s in single], [o.confidence for o in outs], atol=1e-4)
    # Conf = mean over the Next Action tokens of max softmax, recomputed by teacher forcing
    tok = m.processor.tokenizer
    for i, o in enumerate(outs):
        prompt = to_model(encode_prompts(m.processor, [build_messages(b["task"][i], b["state"][i], style="compact")],
                                         [b["image"][i]]), m.model)
        enc = tok(o.raw, return_offsets_mapping=True, add_special_tokens=False)
        ids = torch.tensor([enc.input_ids])
        full = dict(prompt, input_ids=torch.cat([prompt["input_ids"], ids], 1),
                    attention_mask=torch.ones(1, prompt["input_ids"].shape[1] + ids.shape[1], dtype=torch.long))
        if "mm_token_type_ids" in full:
            full["mm_token_type_ids"] = torch.cat([prompt["mm_token_type_ids"], torch.zeros_like(ids)], 1)
        with torch.no_grad():
            logits = m.model(**full).logits[0, prompt["input_ids"].shape[1] - 1 : -1]
        top = logits.float().softmax(-1).max(-1)
        assert top.indices.tolist() == ids[0].tolist()  # greedy decoding produced exactly these tokens
        s, e = next_action_span(o.raw)
        sel = [j for j, (a, z) in enumerate(enc.offset_mapping) if z > s and a < e]
        assert abs(o.confidence - top.values[sel].mean().item()) < 1e-4 and o.confidence > 0.9
    # the fine-tuned copy, saved as a folder, labels a demo through `label --labeler vlm --local-model`
    saved = m.instructor().save_pretrained(tmp_path / "instr")
    data = shutil.copy(labeled, tmp_path / "to_label.hdf5")
    assert label_main(["--data", str(data), "--labeler", "vlm", "--local-model", str(saved), "--overwrite",
                       "--demos", "demo_0", "--every", "27", "--max-tokens", "40", "--image-key", "agentview_image"]) == 0
    import h5py

    with h5py.File(data, "r") as f:  # one query (step 0), held over the demo's 27 steps
        ig = f["data/demo_0/instructions"]
        assert ig.attrs["labeler"] == f"vlm:{saved}" and ig["parsed"][()].all()
        assert set(ig["condition"].asstr()[()]) == {b["label_answer"][0]}
        assert set(ig["next_action"].asstr()[()]) == {b["label_answer"][1]}


@pytest.mark.slow
def test_fit_lora_qwen2vl_config_end_to_end(family_dir, labeled: Path, tmp_path: Path) -> None:
    """`guides-pl fit --config configs/instructor/lora_qwen2vl.yaml` from a folder, on CPU: LoRA via
    peft (bf16 weights, bf16-mixed), trainable count logged, adapter saved, reloaded, generates."""
    from guides_pl.cli import main as cli_main

    folder = family_dir("qwen2-vl")
    save = tmp_path / "saved"
    rc = cli_main(["fit", "--config", str(ROOT / "configs/instructor/lora_qwen2vl.yaml"),
                   f"--model.init_args.model_name_or_path={folder}", f"--data.init_args.data_path={labeled}",
                   f"--model.init_args.save_dir={save}", "--model.init_args.max_new_tokens=32",
                   "--data.init_args.batch_size=4", "--trainer.max_epochs=1", "--trainer.limit_train_batches=2",
                   "--trainer.limit_val_batches=1", "--trainer.accumulate_grad_batches=1",
                   f"--trainer.default_root_dir={tmp_path}", "--trainer.enable_checkpointing=false",
                   "--trainer.logger=lightning.pytorch.loggers.CSVLogger", f"--trainer.logger.save_dir={tmp_path}"])
    assert rc == 0
    rows = list(csv.DictReader(open(next(tmp_path.rglob("metrics.csv")))))
    logged = {k: float(v) for r in rows for k, v in r.items() if v and k in ("trainable_params", "total_params")}
    m = InstructorModule(model_name_or_path=str(folder), finetune="lora", lora_r=16, lora_alpha=32, dtype="bfloat16")
    trainable = sum(p.numel() for p in m.model.parameters() if p.requires_grad)
    assert logged == {"trainable_params": trainable, "total_params": sum(p.numel() for p in m.model.parameters())}
    assert (save / "adapter_model.safetensors").exists() and not (save / "model.safetensors").exists()
    ins = Instructor.from_pretrained(save)
    assert ins.meta["weights"] == "lora-adapter" and ins.meta["base_model"] == str(folder)
    assert type(ins.model.get_base_model()).__name__ == "Qwen2VLForConditionalGeneration"
    state = {"robot0_eef_pos": np.zeros(3), "robot0_gripper_qpos": np.zeros(2)}
    out = ins.generate([np.zeros((32, 32, 3), np.uint8)], [state], ["Lift the cube."])[0]
    assert isinstance(out.raw, str) and 0.0 <= out.confidence <= 1.0


def test_gradient_checkpointing_gives_the_same_lora_gradients(family_dir, labeled: Path) -> None:
    b = _batch(labeled, [0, 20])
    grads = []
    for ckpt in (False, True):
        torch.manual_seed(0)
        m = InstructorModule(model_name_or_path=str(family_dir("qwen2-vl")), finetune="lora", lora_r=4,
                             lora_alpha=8, lora_dropout=0.0, prompt_style="compact", gradient_checkpointing=ckpt)
        m.model.train()
        m.model(**m._encode(b)).loss.backward()
        grads.append({n: p.grad.clone() for n, p in m.model.named_parameters() if p.requires_grad})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for n, g in grads[0].items():
        torch.testing.assert_close(grads[1][n], g, atol=1e-6, rtol=1e-5)


def test_a_template_without_an_assistant_turn_falls_back_to_prompt_plus_answer(labeled: Path) -> None:
    from guides_pl.instructor.models import build_tiny_vlm
    from guides_pl.instructor.processing import encode_training

    _, proc = build_tiny_vlm(image_size=16, vision_hidden=32, vision_layers=1, text_hidden=64, text_layers=1)
    proc.chat_template = ("{% for m in messages %}{% if m['role'] == 'user' %}USER : {% for c in m['content'] %}"
                          "{% if c['type'] == 'image' %}<image>{% else %}{{ c['text'] }}{% endif %}{% endfor %}"
                          "{% endif %}{% endfor %}{% if add_generation_prompt %}ASSISTANT :{% endif %}")
    b = _batch(labeled, [0])
    enc = encode_training(proc, [build_messages(b["task"][0], b["state"][0], style="compact")], b["image"], b["answer"])
    lab = enc["labels"][0]
    # the fallback writes prompt + " " + answer: the answer's first word carries that space ("▁Condition")
    want = proc.tokenizer(" " + b["answer"][0] + "</s>", add_special_tokens=False).input_ids
    assert lab[lab != IGNORE_INDEX].tolist() == want

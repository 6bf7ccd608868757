"""InstructorModule (tiny offline Llava): label masking, full and LoRA fine-tuning, save/load,
and `Instructor.generate` with the paper's confidence."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from test_instructor_labelers import _scripted_lift, _write_hdf5  # noqa: E402

from guides_pl.instructor.dataset import InstructionDataset, collate_instructions  # noqa: E402
from guides_pl.instructor.inference import Instructor, InstructorOutput  # noqa: E402
from guides_pl.instructor.label_cli import main as label_main  # noqa: E402
from guides_pl.instructor.models import build_tiny_tokenizer  # noqa: E402
from guides_pl.instructor.module import InstructorModule  # noqa: E402
from guides_pl.instructor.processing import IGNORE_INDEX  # noqa: E402

TINY = {"tiny_text_hidden": 64, "tiny_text_layers": 1, "tiny_vision_hidden": 32, "tiny_vision_layers": 1,
        "image_size": 16, "prompt_style": "compact"}


@pytest.fixture(scope="module")
def labeled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    obs, _ = _scripted_lift(n_approach=8, n_descend=6, n_grasp=5, n_lift=8)
    rng = np.random.default_rng(0)
    obs["agentview_image"] = rng.integers(0, 255, (len(obs["robot0_eef_pos"]), 16, 16, 3), dtype=np.uint8)
    path = _write_hdf5(tmp_path_factory.mktemp("instr") / "lab.hdf5", [obs, obs])
    assert label_main(["--data", str(path), "--labeler", "kinematic"]) == 0
    return path


def _batch(path: Path, idx: list[int]) -> dict:
    ds = InstructionDataset(path, demos=["demo_0"], image_key="agentview_image")
    return collate_instructions([ds[i] for i in idx])


def test_tokenizer_handles_arbitrary_text() -> None:
    tok = build_tiny_tokenizer()
    ids = tok("Lift the cube 0.12 \u2603 zebra\nNext").input_ids
    assert tok.unk_token_id in ids and tok.convert_tokens_to_ids("\n") in ids
    assert "Lift the cube" in tok.decode(ids)


def test_labels_cover_only_the_answer(labeled: Path) -> None:
    m = InstructorModule(**TINY)
    b = _batch(labeled, [0, 10, 20])
    enc = m._encode(b)
    tok = m.processor.tokenizer
    for i in range(3):
        lab = enc["labels"][i]
        sup = tok.decode(lab[lab != IGNORE_INDEX])
        assert sup.startswith("Condition") and sup.endswith("</s>")
        assert "Robot State" not in sup and "<image>" not in sup
        # every supervised token is a real (non-pad) token of the input
        assert (enc["attention_mask"][i][lab != IGNORE_INDEX] == 1).all()
    image_id = m.model.config.image_token_id
    assert ((enc["input_ids"] == image_id).sum(dim=1) == 4).all()  # (16 / 8)^2 image tokens


def test_full_finetune_learns_and_generate_reports_confidence(labeled: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = InstructorModule(lr=3e-3, **TINY)
    assert m.trainable_fraction == 1.0
    b = _batch(labeled, [0, 12, 17, 25])
    opt = torch.optim.AdamW(m.model.parameters(), lr=3e-3)
    m.model.train()
    first = None
    for _ in range(60):
        loss = m.model(**m._encode(b)).loss
        first = first if first is not None else loss.item()
        loss.backward()
        opt.step()
        opt.zero_grad()
    assert loss.item() < 0.3 * first
    ins = m.instructor()
    outs = ins.generate(b["image"], b["state"], b["task"])
    assert all(isinstance(o, InstructorOutput) for o in outs)
    right = [o.next_action == a for o, a in zip(outs, b["next_action"], strict=True)]
    assert sum(right) >= 3, [(o.raw, a) for o, a in zip(outs, b["next_action"], strict=True)]
    assert all(0.0 <= o.confidence <= 1.0 for o in outs)
    assert np.mean([o.confidence for o, r in zip(outs, right, strict=True) if r]) > 0.5
    # cache: same inputs are not generated again
    again = ins.generate(b["image"], b["state"], b["task"])
    assert again == outs and ins.cache_hits == 4
    # extra context changes the prompt (and the cache key)
    ctx = ins.generate(b["image"][:1], b["state"][:1], b["task"][:1], extra_context=["Example: lift it."])
    assert ins.cache_hits == 4 and len(ctx) == 1
    # save / load round trip (safetensors) gives the same answers
    ins.save_pretrained(tmp_path / "tiny")
    assert (tmp_path / "tiny" / "model.safetensors").exists()
    loaded = Instructor.from_pretrained(tmp_path / "tiny")
    assert loaded.prompt_style == "compact"
    outs2 = loaded.generate(b["image"], b["state"], b["task"])
    assert [o.raw for o in outs2] == [o.raw for o in outs]
    np.testing.assert_allclose([o.confidence for o in outs2], [o.confidence for o in outs], atol=1e-5)


def _lora_steps(m: InstructorModule, b: dict) -> torch.Tensor:
    frozen = {n: p.detach().clone() for n, p in m.model.named_parameters() if not p.requires_grad}
    opt = torch.optim.AdamW([p for p in m.model.parameters() if p.requires_grad], lr=1e-2)
    m.model.train()
    for _ in range(3):
        m.model(**m._encode(b)).loss.backward()
        opt.step()
        opt.zero_grad()
    assert all(torch.equal(p, frozen[n]) for n, p in m.model.named_parameters() if n in frozen)
    m.model.eval()
    with torch.no_grad():
        return m.model(**m._encode(b)).logits


def test_lora_on_a_local_hf_checkpoint_saves_and_loads_the_adapter(labeled: Path, tmp_path: Path) -> None:
    """The real-VLM path, offline: a plain HF folder as `model_name_or_path`, LoRA on all Linear
    layers of its language model, adapter-only save, base + adapter on load."""
    from guides_pl.instructor.models import build_tiny_vlm

    torch.manual_seed(0)
    base, processor = build_tiny_vlm(image_size=16, vision_hidden=32, vision_layers=1, text_hidden=64, text_layers=1)
    base.save_pretrained(tmp_path / "base")
    processor.save_pretrained(tmp_path / "base")
    plain = Instructor.from_pretrained(tmp_path / "base")  # a plain HF VLM folder works as is
    assert plain.meta["finetune"] == "none" and plain.prompt_style == "full"

    m = InstructorModule(model_name_or_path=str(tmp_path / "base"), finetune="lora", lora_r=4, lora_alpha=8,
                         prompt_style="compact")
    assert 0.0 < m.trainable_fraction < 0.2
    names = [n for n, p in m.model.named_parameters() if p.requires_grad]
    assert names and all("lora_" in n for n in names)
    assert any("language_model" in n for n in names) and not any("vision_tower" in n for n in names)
    b = _batch(labeled, [0, 20])
    ref = _lora_steps(m, b)
    out = m.instructor().save_pretrained(tmp_path / "adapter")
    assert (out / "adapter_model.safetensors").exists() and not (out / "model.safetensors").exists()
    loaded = Instructor.from_pretrained(out)
    assert loaded.meta["weights"] == "lora-adapter"
    with torch.no_grad():
        got = loaded.model(**m._encode(b)).logits
    torch.testing.assert_close(got, ref, atol=1e-4, rtol=1e-4)


def test_lora_on_the_tiny_model_is_merged_on_save(labeled: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    m = InstructorModule(finetune="lora", lora_r=4, lora_alpha=8, **TINY)
    b = _batch(labeled, [0, 20])
    ref = _lora_steps(m, b)
    loaded = Instructor.from_pretrained(m.instructor().save_pretrained(tmp_path / "lora"))
    # the random-init tiny base exists nowhere else, so the adapters are merged into full weights
    assert loaded.meta["weights"] == "full" and loaded.meta["finetune"] == "lora"
    with torch.no_grad():
        got = loaded.model(**m._encode(b)).logits
    torch.testing.assert_close(got, ref, atol=1e-4, rtol=1e-4)


def test_a_loaded_checkpoint_trains_in_train_mode(tmp_path: Path) -> None:
    """HF `from_pretrained` returns eval mode and Lightning keeps submodules' modes at fit start,
    so a loaded VLM (here a saved tiny one) would fine-tune with dropout off, LoRA's included."""
    from guides_pl.instructor.models import build_tiny_vlm

    base, processor = build_tiny_vlm(image_size=16, vision_hidden=32, vision_layers=1, text_hidden=64, text_layers=1)
    base.save_pretrained(tmp_path / "base")
    processor.save_pretrained(tmp_path / "base")
    for finetune in ("full", "lora"):
        m = InstructorModule(model_name_or_path=str(tmp_path / "base"), finetune=finetune, lora_r=4, lora_alpha=8,
                             lora_dropout=0.1)
        in_eval = [n for n, mod in m.model.named_modules() if not mod.training]
        assert not in_eval, f"{finetune}: {len(in_eval)} modules in eval mode, e.g. {in_eval[:3]}"


@pytest.mark.slow
def test_fit_from_config_via_guides_pl_cli(labeled: Path, tmp_path: Path) -> None:
    from guides_pl.cli import main as cli_main

    cfg = Path(__file__).parents[1] / "configs" / "instructor" / "tiny_lift.yaml"
    save = tmp_path / "saved"
    rc = cli_main(["fit", "--config", str(cfg), f"--data.init_args.data_path={labeled}",
                   "--data.init_args.batch_size=8", f"--model.init_args.save_dir={save}",
                   "--model.init_args.image_size=16", "--trainer.max_epochs=1", "--trainer.limit_train_batches=2",
                   "--trainer.limit_val_batches=1", f"--trainer.default_root_dir={tmp_path}",
                   "--trainer.logger=false", "--trainer.enable_checkpointing=false"])
    assert rc == 0
    ins = Instructor.from_pretrained(save)
    assert ins.generate([None], [{"robot0_eef_pos": np.zeros(3), "robot0_gripper_qpos": np.zeros(2)}], ["Lift"])[0].raw is not None


def test_updated_archive_is_not_served_from_the_old_extraction(tmp_path: Path) -> None:
    """A zoo update downloads a new archive over the old one; loading must re-extract it."""
    import tarfile

    m = InstructorModule(**TINY)
    archive = tmp_path / "cache" / "instr.tar.gz"
    archive.parent.mkdir()
    for n_tokens in (7, 9):
        folder = Instructor(m.model, m.processor, max_new_tokens=n_tokens).save_pretrained(tmp_path / f"v{n_tokens}")
        with tarfile.open(archive, "w:gz") as tf:
            for p in sorted(folder.iterdir()):
                tf.add(p, arcname=p.name)
        assert Instructor.from_pretrained(archive).max_new_tokens == n_tokens

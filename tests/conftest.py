"""Shared fixtures: small real data collected in robosuite once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # 2-core machines: intra-op threads fight the test runner and each other.
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def lift_hdf5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four successful Lift demos from the scripted expert, low-dim obs, with labels absent."""
    from guides_pl.envs.collect import collect

    out = tmp_path_factory.mktemp("data") / "lift.hdf5"
    return collect(task="Lift", n_episodes=4, out_path=out, seed=0, workers=1)


@pytest.fixture(scope="session")
def lift_hdf5_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two Lift demos with a 32x32 `agentview` camera."""
    from guides_pl.envs.collect import collect

    out = tmp_path_factory.mktemp("data_img") / "lift_img.hdf5"
    return collect(task="Lift", n_episodes=2, out_path=out, seed=0, workers=1, cameras=("agentview",), image_size=32)


def _labeled_copy(src: Path, tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """A copy of `src` labeled by `guides-pl label --directions` (kinematic-v1-dir)."""
    import shutil

    from guides_pl.instructor.label_cli import main as label_main

    path = tmp_path_factory.mktemp("labeled") / name
    shutil.copy(src, path)
    assert label_main(["--data", str(path), "--directions"]) == 0
    return path


@pytest.fixture(scope="session")
def lift_hdf5_dir_labeled(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`lift_hdf5` with direction labels (read-only: copy it before changing it)."""
    return _labeled_copy(lift_hdf5, tmp_path_factory, "lift_labeled.hdf5")


@pytest.fixture(scope="session")
def lift_hdf5_images_dir_labeled(lift_hdf5_images: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`lift_hdf5_images` with direction labels (read-only: copy it before changing it)."""
    return _labeled_copy(lift_hdf5_images, tmp_path_factory, "lift_img_labeled.hdf5")


@pytest.fixture(scope="session")
def tiny_base_ckpt(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real base checkpoint (tiny BC-Transformer on object-state obs) written by Lightning after
    one gradient step."""
    import lightning.pytorch as pl

    from guides_pl.data import RobomimicDataModule
    from guides_pl.policies.lightning_modules import BCTransformerModule

    out = tmp_path_factory.mktemp("tiny_base") / "model.ckpt"
    obs = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=obs, frame_stack=4, batch_size=4)
    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 epoch_every_n_steps=1)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    trainer.save_checkpoint(out)
    return out


@pytest.fixture(scope="session")
def tiny_guides_ckpt(lift_hdf5: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(a GUIDES checkpoint fine-tuned for 4 steps from a 3-step tiny BC-Transformer base, the
    kinematically labeled copy of `lift_hdf5`). The base sits beside it as `base.ckpt`."""
    import shutil

    import lightning.pytorch as pl
    import torch

    from guides_pl.data import RobomimicDataModule
    from guides_pl.guidance.finetune import GuidanceFinetune
    from guides_pl.instructor.label_cli import main as label_main
    from guides_pl.policies.lightning_modules import BCTransformerModule

    root = tmp_path_factory.mktemp("guided")
    labeled = root / "lift_labeled.hdf5"
    shutil.copy(lift_hdf5, labeled)
    assert label_main(["--data", str(labeled)]) == 0

    def fit(module: pl.LightningModule, **kw) -> pl.Trainer:
        t = pl.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                       enable_model_summary=False, default_root_dir=str(root), **kw)
        t.fit(module, RobomimicDataModule(str(labeled), frame_stack=4, batch_size=16, train_filter_key=None,
                                          valid_filter_key=None))
        return t

    torch.manual_seed(0)
    base = BCTransformerModule(config={"embed_dim": 32, "num_layers": 1, "num_heads": 2, "context_length": 4},
                               epoch_every_n_steps=3)
    fit(base, max_epochs=1).save_checkpoint(str(root / "base.ckpt"))
    guides = GuidanceFinetune(str(root / "base.ckpt"), guidance="aem", aem={"d_aem": 8}, schedule_override=1,
                              eta_budget=None)
    fit(guides, max_steps=4).save_checkpoint(str(root / "guides.ckpt"))
    return root / "guides.ckpt", labeled


@pytest.fixture(scope="session")
def fit_tiny_instructor():
    """A function that trains a tiny offline Instructor (random-init LLaVA, word-level tokenizer)
    to give `answers` for `messages` + `images`, until the loss is below `target_loss`."""

    def fit(extra_corpus: list[str], messages: list, images: list, answers: list[str], target_loss: float = 0.1):
        import torch

        from guides_pl.instructor.inference import Instructor
        from guides_pl.instructor.models import build_tiny_tokenizer, build_tiny_vlm, default_corpus
        from guides_pl.instructor.processing import encode_training

        model, proc = build_tiny_vlm(build_tiny_tokenizer(default_corpus() + extra_corpus), text_hidden=64,
                                     vision_hidden=32)
        enc = encode_training(proc, messages, images, answers)
        opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
        for _ in range(80):
            loss = model(**enc).loss
            opt.zero_grad()
            loss.backward()
            opt.step()
            if loss.item() < target_loss:
                break
        return Instructor(model, proc, max_new_tokens=24)

    return fit

"""`RolloutEvaluation` during training: metrics in the logger (wandb offline), mp4 videos uploaded,
and best-success checkpoints through `ModelCheckpoint(monitor=callback.monitor)`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

LOW_DIM = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def test_callback_logs_rollouts_to_wandb_offline_with_videos(lift_hdf5: Path, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import lightning.pytorch as pl
    from lightning.pytorch.loggers import WandbLogger

    from guides_pl.data import RobomimicDataModule
    from guides_pl.evaluation.callback import RolloutEvaluation
    from guides_pl.policies.lightning_modules import BCTransformerModule

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    pl.seed_everything(0)
    dm = RobomimicDataModule(str(lift_hdf5), obs_keys=LOW_DIM, frame_stack=4, seq_length=1, batch_size=8)
    module = BCTransformerModule(config=dict(context_length=4, embed_dim=16, num_layers=1, num_heads=2),
                                 epoch_every_n_steps=2, lr=1e-3)
    # Evaluate every 2nd epoch: on epoch 0 neither the callback nor the aligned ModelCheckpoint runs.
    rollouts = RolloutEvaluation(every_n_epochs=2, n_episodes=2, horizon=20, n_workers=0, video_episodes=1,
                                 video_size=64, seed=5, dirpath=str(tmp_path / "rollouts"))
    best = rollouts.best_checkpoint(dirpath=str(tmp_path / "best"))
    logger = WandbLogger(project="guides-pl-test", offline=True, save_dir=str(tmp_path))
    trainer = pl.Trainer(max_epochs=2, accelerator="cpu", devices=1, logger=logger, callbacks=[rollouts, best],
                         enable_progress_bar=False, enable_model_summary=False, limit_val_batches=1,
                         num_sanity_val_steps=0)
    trainer.fit(module, datamodule=dm)
    logger.experiment.finish()

    assert rollouts.monitor == "eval/success_rate"
    for key in ("eval/success_rate", "eval/mean_return", "eval/mean_length", "eval/success_ci_high"):
        assert key in trainer.callback_metrics, key
    result = rollouts.last_result
    assert result is not None and [e.seed for e in result.episodes] == [5, 6]
    assert float(trainer.callback_metrics["eval/success_rate"]) == result.success_rate
    assert float(trainer.callback_metrics["eval/mean_length"]) == pytest.approx(result.summary()["mean_length"])
    # Only the epoch-1 evaluation ran (every_n_epochs=2).
    assert sorted(p.name for p in (tmp_path / "rollouts").glob("epoch_*.json")) == ["epoch_0001_rank0.json"]
    doc = json.loads((tmp_path / "rollouts" / "epoch_0001_rank0.json").read_text())
    assert doc["metrics"]["eval/success_rate"] == result.success_rate

    video = tmp_path / "rollouts" / "videos" / "epoch_0001" / "episode_0000.mp4"
    assert rollouts.last_videos == [str(video)] and video.stat().st_size > 1000
    (run_dir,) = (tmp_path / "wandb").glob("offline-run-*")
    uploaded = list(run_dir.rglob("media/videos/**/*.mp4"))
    assert len(uploaded) == 1 and uploaded[0].stat().st_size == video.stat().st_size
    assert list(run_dir.glob("*.wandb"))  # the offline run log holds the logged metrics

    assert best.monitor == "eval/success_rate" and Path(best.best_model_path).is_file()
    assert "success" in Path(best.best_model_path).name and best.best_model_score is not None

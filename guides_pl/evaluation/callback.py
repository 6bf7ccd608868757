"""`RolloutEvaluation`: roll the policy out in robosuite during training, like robomimic does.

Every `every_n_epochs` epochs (at the end of the training epoch, after validation) the callback
saves the current weights to a rollout checkpoint, runs `n_episodes` seeded episodes in worker
subprocesses that rebuild the policy from that checkpoint, and logs

* `<prefix>/success_rate` (a `SuccessRate` torchmetrics Metric), `<prefix>/success_ci_low|high`,
* `<prefix>/mean_return`, `<prefix>/mean_length` (torchmetrics `MeanMetric`),

to every active logger. Under DDP each rank runs the episodes i with i % world_size == rank and
the metrics pool them, so the logged rate is over all `n_episodes`. The first `video_episodes`
episodes are saved as mp4 under `<dirpath>/videos/epoch_XXXX/` and uploaded when a
`WandbLogger` is active.

Best-success checkpoints: `ModelCheckpoint(monitor=callback.monitor, mode="max",
every_n_epochs=callback.every_n_epochs, save_on_train_epoch_end=True)`, which
`best_checkpoint()` builds.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from torchmetrics import MeanMetric

from guides_pl.evaluation.metrics import SuccessRate
from guides_pl.evaluation.report import write_json
from guides_pl.evaluation.results import RolloutResult
from guides_pl.evaluation.rollout import RolloutConfig, run_rollouts
from guides_pl.evaluation.specs import PolicySpec, read_checkpoint_metadata


class RolloutEvaluation(Callback):
    """Periodic rollouts in the task's env, logged as metrics and videos.

    Args:
        every_n_epochs: evaluate after epochs e with (e + 1) % every_n_epochs == 0 (the epochs
            `ModelCheckpoint(every_n_epochs=...)` saves on).
        n_episodes: episodes per evaluation; episode i uses seed `seed + i` every time, so
            evaluations of successive epochs see the same initial states.
        horizon: H, steps per episode.
        n_workers: env worker subprocesses per rank (0: in the training process).
        video_episodes: the first this many episodes are recorded as mp4.
        seed: base seed.
        env_args: robomimic env_args; default: the module's `env_args` (from its data module).
        policy_entry / policy_options: `PolicySpec` entry and options that rebuild the policy
            from the saved checkpoint; "auto": "guided" for a GUIDES fine-tune (its
            `policy_options` name the instruction source, e.g. {"source": "demo_oracle", "dataset":
            ...}), "checkpoint" for a base policy.
        prefix: metric namespace.
        dirpath: where rollout checkpoints, videos and JSON go (default:
            `<trainer.default_root_dir>/rollouts`).
        video_camera / video_size: camera and size (pixels) of the videos.
        episode_timeout_s: hung-worker limit (see `RolloutConfig`).
    """

    def __init__(
        self,
        every_n_epochs: int = 50,
        n_episodes: int = 50,
        horizon: int = 400,
        n_workers: int = 1,
        video_episodes: int = 0,
        seed: int = 0,
        env_args: dict[str, Any] | None = None,
        policy_entry: str = "auto",
        policy_options: dict[str, Any] | None = None,
        prefix: str = "eval",
        dirpath: str | None = None,
        video_camera: str = "agentview",
        video_size: int = 128,
        episode_timeout_s: float | None = None,
    ) -> None:
        super().__init__()
        if every_n_epochs < 1 or n_episodes < 1 or horizon < 1:
            raise ValueError("RolloutEvaluation: every_n_epochs, n_episodes and horizon must be >= 1")
        self.every_n_epochs = every_n_epochs
        self.n_episodes = n_episodes
        self.horizon = horizon
        self.n_workers = n_workers
        self.video_episodes = video_episodes
        self.seed = seed
        self.env_args = env_args
        self.policy_entry = policy_entry
        self.policy_options = dict(policy_options or {})
        self.prefix = prefix
        self.dirpath = dirpath
        self.video_camera = video_camera
        self.video_size = video_size
        self.episode_timeout_s = episode_timeout_s
        self.success_rate = SuccessRate()
        self.mean_return = MeanMetric()
        self.mean_length = MeanMetric()
        self.last_result: RolloutResult | None = None
        self.last_metrics: dict[str, float] = {}
        self.last_videos: list[str] = []

    @property
    def monitor(self) -> str:
        """The metric name to pass to `ModelCheckpoint(monitor=...)` / `EarlyStopping`."""
        return f"{self.prefix}/success_rate"

    def best_checkpoint(self, dirpath: str | None = None, save_top_k: int = 1, **kwargs: Any) -> ModelCheckpoint:
        """A `ModelCheckpoint` keeping the best-success checkpoints, aligned with this callback."""
        return ModelCheckpoint(
            dirpath=dirpath, monitor=self.monitor, mode="max", save_top_k=save_top_k,
            every_n_epochs=self.every_n_epochs, save_on_train_epoch_end=True,
            filename=kwargs.pop("filename", "best-epoch{epoch:04d}-success{" + self.monitor + ":.3f}"),
            auto_insert_metric_name=kwargs.pop("auto_insert_metric_name", False), **kwargs,
        )

    def _root(self, trainer: pl.Trainer) -> Path:
        root = self.dirpath or os.path.join(trainer.default_root_dir, "rollouts")
        return Path(trainer.strategy.broadcast(root, src=0))

    def _env_args(self, pl_module: pl.LightningModule, trainer: pl.Trainer, meta: dict[str, Any]) -> dict[str, Any] | None:
        sources = (self.env_args, getattr(pl_module, "env_args", None), meta.get("env_args"),
                   getattr(trainer.datamodule, "env_args", None))
        return next((dict(s) for s in sources if s), None)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every_n_epochs != 0:
            return
        self.evaluate(trainer, pl_module)

    def evaluate(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> dict[str, float]:
        """Run one evaluation now and log it; returns the logged (pooled) metrics."""
        epoch = trainer.current_epoch
        root = self._root(trainer)
        # Workers rebuild the policy from a checkpoint of the current weights, exactly as a user
        # loading it would. A collective call: every rank saves (rank 0 writes).
        ckpt = root / "rollout_policy.ckpt"
        trainer.save_checkpoint(ckpt, weights_only=True)
        rank, world = trainer.global_rank, trainer.world_size
        config = RolloutConfig(
            n_episodes=self.n_episodes, horizon=self.horizon, seed=self.seed, n_workers=self.n_workers,
            video_episodes=self.video_episodes, video_dir=str(root / "videos" / f"epoch_{epoch:04d}"),
            video_camera=self.video_camera, video_size=self.video_size, episode_timeout_s=self.episode_timeout_s,
            episode_indices=list(range(rank, self.n_episodes, world)),
        )
        meta = read_checkpoint_metadata(ckpt)
        entry = self.policy_entry
        if entry == "auto":  # a GUIDES fine-tune rolls out with its guidance, a base policy without
            entry = "guided" if meta.get("kind") == "guidance" else "checkpoint"
        spec = PolicySpec(entry, str(ckpt), self.policy_options)
        result = run_rollouts(spec, self._env_args(pl_module, trainer, meta), config)
        self.last_result = result

        device = pl_module.device
        for m in (self.success_rate, self.mean_return, self.mean_length):
            m.to(device)
            m.reset()
        if result.episodes:
            self.success_rate.update(torch.tensor([e.success for e in result.episodes], device=device))
            self.mean_return.update(torch.tensor([e.episode_return for e in result.episodes], dtype=torch.float32, device=device))
            self.mean_length.update(torch.tensor([float(e.length) for e in result.episodes], device=device))
        # compute() syncs across ranks: every rank logs the same pooled value (no sync_dist).
        lo, hi = self.success_rate.interval()
        metrics = {
            self.monitor: float(self.success_rate.compute()),
            f"{self.prefix}/success_ci_low": lo,
            f"{self.prefix}/success_ci_high": hi,
            f"{self.prefix}/mean_return": float(self.mean_return.compute()),
            f"{self.prefix}/mean_length": float(self.mean_length.compute()),
        }
        pl_module.log_dict({k: torch.tensor(v, dtype=torch.float32) for k, v in metrics.items()},
                           on_step=False, on_epoch=True, sync_dist=False)
        self.last_metrics = metrics
        write_json([result], root / f"epoch_{epoch:04d}_rank{rank}.json", extra={"epoch": epoch, "metrics": metrics})
        self.last_videos = [e.video for e in result.episodes if e.video]
        if trainer.is_global_zero and self.last_videos:
            self._upload_videos(trainer, self.last_videos)
        return metrics

    def _upload_videos(self, trainer: pl.Trainer, videos: list[str]) -> None:
        from lightning.pytorch.loggers import WandbLogger

        for logger in trainer.loggers:
            if isinstance(logger, WandbLogger):
                names = [Path(v).stem for v in videos]
                logger.log_video(f"{self.prefix}/videos", videos, step=trainer.global_step,
                                 caption=[f"epoch {trainer.current_epoch} {n}" for n in names], format=["mp4"] * len(videos))

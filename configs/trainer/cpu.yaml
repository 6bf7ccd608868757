# Trainer for CPU runs. Checkpoints: every 10 epochs (`epoch=N.ckpt`, kept), `last.ckpt`, and the
# best by validation loss (`best.ckpt`). Each holds the policy config, normalization statistics,
# env metadata and the wandb run id (checkpoint["guides_pl"]); resume exactly with
#   guides-pl fit --config ... --ckpt_path runs/.../checkpoints/last.ckpt
# Logging: wandb (offline without an account; GUIDES_PL_LOGGER=csv or WANDB_MODE=disabled for CSV).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 50
  log_every_n_steps: 10
  check_val_every_n_epoch: 1
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: guides-pl
      save_dir: runs
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        filename: "epoch={epoch}"
        auto_insert_metric_name: false
        every_n_epochs: 10
        save_top_k: -1
        save_last: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        filename: best
        monitor: val/loss
        mode: min
        save_top_k: 1
        enable_version_counter: false
    - class_path: lightning.pytorch.callbacks.RichProgressBar
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: epoch

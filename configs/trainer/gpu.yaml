# Trainer for one or more GPUs (DDP when devices > 1). Same checkpoints as cpu.yaml.
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 1
  strategy: auto            # devices > 1: ddp
  precision: 32-true
  max_epochs: 2000
  log_every_n_steps: 50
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
        every_n_epochs: 50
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

# Trainer for one or more GPUs. Same checkpoints as cpu.yaml. See docs/real_models.md.
#   one GPU:   guides-pl fit --config configs/data/... --config configs/policy/bc_transformer.yaml \
#                            --config configs/trainer/gpu.yaml
#   many:      ... --trainer.devices 8 --trainer.strategy ddp [--trainer.num_nodes 2]
# Under DDP `data.init_args.batch_size` is per device (global batch = batch_size x devices x
# num_nodes x accumulate_grad_batches); checkpoints and the saved Instructor are written by rank 0;
# RolloutEvaluation splits its episodes over the ranks and pools the success rate.
# Policies train in full precision (robomimic's default); the Instructor config sets bf16-mixed.
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 1
  num_nodes: 1
  strategy: auto            # devices > 1: ddp (auto picks it too)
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

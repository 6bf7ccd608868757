# Add after configs/trainer/cpu.yaml to keep a checkpoint of every epoch (`epoch=N.ckpt`) under a
# named CSV logger folder — for choosing a mid-range base checkpoint (neither ~0% nor ~100%
# success) for a GUIDES-vs-control experiment. Override the name per run:
#   --trainer.logger.init_args.name lift_diffusion --trainer.logger.init_args.version base
trainer:
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args: {save_dir: runs, name: guides-pl, version: base}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        filename: "epoch={epoch}"
        auto_insert_metric_name: false
        every_n_epochs: 1
        save_top_k: -1
        save_last: true

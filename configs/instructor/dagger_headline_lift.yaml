# DAgger-style Instructor for the Lift headline (issue 18): the headline Instructor
# (tiny_headline.yaml, 220 demos of three tasks) fine-tuned on Lift's 60 labeled demos plus 40
# episodes of the Lift base policy's own states labeled by the expert oracle, so that it is
# trained where it is queried (its on-policy agreement was 32-35% against 87.5% on held-out demo
# frames). Rollout episode seeds 5000-5039; the headline evaluates on 1000-1049.
#   guides-pl relabel-rollouts --ckpt runs/lift/base/checkpoints/last.ckpt --like data/lift60_img.hdf5 \
#       --episodes 40 --seed 5000 --horizon 200 --camera agentview --image-size 32 --out data/lift_dagger40.hdf5
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/dagger_headline_lift.yaml
model:
  class_path: guides_pl.instructor.module.InstructorModule
  init_args:
    model_name_or_path: runs/instructor/tiny_headline   # start from the headline Instructor
    finetune: full
    image_size: 32
    prompt_style: compact
    lr: 0.0005
    weight_decay: 0.01
    warmup_steps: 20
    max_new_tokens: 40
    val_generate_batches: 1
    save_dir: runs/instructor/tiny_headline_dagger_lift
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: [data/lift60_img.hdf5, data/lift_dagger40.hdf5]
    image_key: agentview_image
    batch_size: 32
    val_fraction: 0.2
    stride: 2
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 4
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  default_root_dir: runs/instructor/tiny_headline_dagger_lift

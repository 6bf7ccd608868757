# DAgger-style Instructor for the clean Lift headline (issue 30, item 6: the arm where the
# Instructor's on-policy accuracy is lowest; Lift's whole instruction agreed with the oracle on
# 22% of the policy's states, against 84% of the verbs on held-out demo frames). It starts from the
# Lift headline Instructor (runs/instructor/tiny_headline_lift, zoo:lift-blind-instructor-tiny) and
# trains on Lift's 60 labeled demos plus 40 episodes of the blind base policy's own states labeled
# by the expert oracle (the demos' expert style, drawn per episode; the demos' labeler,
# kinematic-v1-dir), so that it is trained where it is queried. Its tokenizer is the starting
# Instructor's, and `fit` refuses a relabeled target it cannot say back unchanged.
# Rollout episode seeds 5000-5039: apart from the selection (2000+) and test (7000-7049) ranges.
#   guides-pl relabel-rollouts --ckpt runs/lift/base/checkpoints/epoch=149.ckpt --like data/lift60_img.hdf5 \
#       --episodes 40 --seed 5000 --horizon 200 --camera agentview --image-size 32 --workers 2 --out data/lift_dagger40.hdf5
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/dagger_headline_lift.yaml
# The headline's `guides_dagger` arm (configs/experiments/headline_lift.yaml) queries it with the
# GUIDES arm's weights.
model:
  class_path: guides_pl.instructor.module.InstructorModule
  init_args:
    model_name_or_path: runs/instructor/tiny_headline_lift   # start from the Lift headline Instructor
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

# DAgger on the guided policy's states, PickPlaceCanNarrow (issue 18, item 2): the headline
# Instructor (tiny_headline.yaml, 220 demos of three tasks) fine-tuned on the can's 80 labeled demos
# plus 30 episodes of the seed-0 GUIDES policy *guided by that Instructor* (the states it meets in
# the headline), each step labeled by the expert oracle. Episode seeds 5000-5029; the headline
# evaluates on 1000-1049.
#   guides-pl relabel-rollouts --ckpt runs/experiments/headline_can/guides/seed_0/final.ckpt \
#       --entry guided --options configs/rollout/headline_can_instructor.yaml --like data/cann80_img.hdf5 \
#       --episodes 30 --seed 5000 --horizon 400 --camera agentview --image-size 32 --workers 2 \
#       --out data/can_dagger_guided30.hdf5
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/dagger_headline_can.yaml
# then the arm guides_dagger of configs/experiments/headline_can.yaml.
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
    save_dir: runs/instructor/tiny_headline_dagger_can
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: [data/cann80_img.hdf5, data/can_dagger_guided30.hdf5]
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
  default_root_dir: runs/instructor/tiny_headline_dagger_can

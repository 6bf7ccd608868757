# The headline's Instructor (issue 18): the tiny offline VLM trained on every labeled demo of the
# three headline tasks (60 Lift + 80 StackNarrow + 80 PickPlaceCanNarrow), each policy seeing 40 of
# its own task's and no camera: the stand-in for a pre-trained VLM that knows more than the policy.
#   guides-pl label --data data/<each file>.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml
model:
  class_path: guides_pl.instructor.module.InstructorModule
  init_args:
    model_name_or_path: null
    finetune: full
    image_size: 32
    tiny_text_hidden: 128
    tiny_text_layers: 2
    tiny_vision_hidden: 64
    tiny_vision_layers: 2
    prompt_style: compact
    lr: 0.002
    weight_decay: 0.01
    warmup_steps: 20
    max_new_tokens: 40
    val_generate_batches: 1
    save_dir: runs/instructor/tiny_headline
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: [data/lift60_img.hdf5, data/stackn80_img.hdf5, data/cann80_img.hdf5]
    image_key: agentview_image
    batch_size: 32
    val_fraction: 0.2
    stride: 2
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 6
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  default_root_dir: runs/instructor/tiny_headline

# Stage-2 fine-tune of the tiny offline Instructor on kinematic labels (CPU, minutes).
#   guides-pl label --data data/lift_img.hdf5 --labeler kinematic
#   guides-pl fit --config configs/instructor/tiny_lift.yaml --data.init_args.data_path data/lift_img.hdf5
# The tiny VLM has random weights: LoRA cannot adapt it, so it is trained fully (finetune: full).
# "compact" drops the constant system-instruction text from the prompt (same fields otherwise).
# Measured with this recipe: 90.0% Next-Action verb accuracy on 5 held-out Lift demos (369 steps),
# trained on 35 (zoo:lift-instructor-tiny; model_zoo/cards/lift-instructor-tiny.md):
#   python3 benchmarks/instructor_quality.py --data lift40_img.hdf5 --test-demos 5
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
    save_dir: runs/instructor/tiny_lift
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: data/lift_img.hdf5
    image_key: agentview_image
    batch_size: 32
    val_fraction: 0.2
    stride: 2
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 8
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  default_root_dir: runs/instructor/tiny_lift

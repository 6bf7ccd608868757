# Stage-2 fine-tune of the tiny offline Instructor on kinematic labels of Door (CPU).
#   guides-pl label --data data/door_img.hdf5 --labeler kinematic
#   guides-pl fit --config configs/instructor/tiny_door.yaml --data.init_args.data_path data/door_img.hdf5
# The tiny VLM has random weights: LoRA cannot adapt it, so it is trained fully (finetune: full).
# "compact" drops the constant system-instruction text from the prompt (same fields otherwise).
# Measured with this recipe (4 epochs, 50 scripted Door demos, 220 s on a loaded 2-core machine):
# validation verb accuracy 0.781 on one generated batch (32 steps) of the 5 held-out demos.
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
    save_dir: runs/instructor/tiny_door
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: data/door_img.hdf5
    image_key: agentview_image
    batch_size: 32
    val_fraction: 0.2
    stride: 3  # Door demos are ~2x longer than Lift's and move slowly: every 3rd step suffices
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 8
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  default_root_dir: runs/instructor/tiny_door

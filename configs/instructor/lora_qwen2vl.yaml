# Stage-2 LoRA fine-tune of a real VLM (needs the checkpoint locally or in the HF cache, and a GPU).
#   guides-pl fit --config configs/instructor/lora_qwen2vl.yaml --data.init_args.data_path data/lift_img.hdf5
model:
  class_path: guides_pl.instructor.module.InstructorModule
  init_args:
    model_name_or_path: Qwen/Qwen2-VL-2B-Instruct
    finetune: lora
    lora_r: 16
    lora_alpha: 32
    lora_dropout: 0.05
    lora_target_modules: null   # all Linear layers of the language model
    prompt_style: full
    lr: 0.0002
    warmup_steps: 50
    max_new_tokens: 64
    dtype: bfloat16
    save_dir: runs/instructor/qwen2vl_lora
    merge_lora_on_save: false
data:
  class_path: guides_pl.instructor.dataset.InstructorDataModule
  init_args:
    data_path: data/lift_img.hdf5
    image_key: agentview_image
    batch_size: 8
    stride: 2
trainer:
  accelerator: auto
  devices: 1
  precision: bf16-mixed
  max_epochs: 3
  accumulate_grad_batches: 4
  default_root_dir: runs/instructor/qwen2vl_lora

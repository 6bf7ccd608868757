# Stage-2 LoRA fine-tune of a real VLM (the checkpoint locally or in the HF cache; a GPU at real size).
#   guides-pl fit --config configs/instructor/lora_qwen2vl.yaml --data.init_args.data_path data/lift_img.hdf5 \
#                 --model.init_args.model_name_or_path /path/to/Qwen2-VL-2B-Instruct
# Any AutoModelForImageTextToText folder works (Qwen2-VL, Qwen2.5-VL, SmolVLM/Idefics3, LLaVA);
# per-family differences are handled in guides_pl/instructor/families.py. This exact config runs
# on CPU from a tiny random-weight Qwen2-VL copy in tests/test_instructor_real_families.py.
# Peak GPU memory at this batch / precision (84 px camera): ESTIMATES from
#   python benchmarks/instructor_memory.py --family qwen2-vl --size 2b   (and --size 7b)
# (not measured on a GPU yet; see docs/real_models.md).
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
    gradient_checkpointing: false   # true: recompute decoder layers in backward (7B on a 24-40 GB GPU)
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

# Ablation "no task description in the AEM": ψ_η sees the step instruction only (no
# cross-attention over the task description); everything else as guides_bc_transformer_cpu.yaml.
model:
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: runs/lift_bc_transformer/checkpoints/last.ckpt
    guidance: aem
    inject_at: null
    aem: {d_aem: 8, n_heads: 2, use_task: false}
    lr: 1.0e-4
    weight_decay: 0.01
    aem_lr: null
    aem_weight_decay: null
    min_epochs: 5
    eta_budget: 0.05
    epoch_every_n_steps: base

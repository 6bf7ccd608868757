# The attribution control: exactly the GUIDES arm's trainable parameters (φ frozen and in eval
# mode, D trains), optimizer, data and schedule as guides_bc_transformer_cpu.yaml, with no guidance
# (g = None, no ψ_η). GUIDES − control_frozen is what ψ_η and g add; `inject_at` must match the
# GUIDES arm's (it decides which parameters are φ).
#   guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/guidance/control_frozen_bc_transformer_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --model.base_ckpt runs/.../last.ckpt
model:
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: runs/lift_bc_transformer/checkpoints/last.ckpt
    guidance: none
    inject_at: null                 # as the GUIDES arm (guides_bc_transformer_cpu.yaml)
    trainable: decoder
    optimizer: finetune
    aem: {d_aem: 8, n_heads: 2}     # only counted, for the schedule
    lr: 1.0e-4
    weight_decay: 0.01
    min_epochs: 5
    eta_budget: 0.05
    epoch_every_n_steps: base

# The control arm: the same base checkpoint, data, optimizer and schedule as
# guides_bc_transformer_cpu.yaml, with no guidance (g = None, no ψ_η). Its E_η is computed from
# the |η| of the AEM it would have had (same `aem:`), so both arms train equally long.
#   guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/guidance/control_bc_transformer_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --model.base_ckpt runs/.../last.ckpt
model:
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: runs/lift_bc_transformer/checkpoints/last.ckpt
    guidance: none
    aem: {d_aem: 8, n_heads: 2}     # only counted, for the schedule
    lr: 1.0e-4
    weight_decay: 0.01
    min_epochs: 5
    eta_budget: 0.05
    epoch_every_n_steps: base

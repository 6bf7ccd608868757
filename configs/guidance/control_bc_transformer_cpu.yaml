# The seed's control arm: the base run continues (Methods: a base of 900 epochs "continued
# training for an additional 100 epochs ... with and without GUIDES"). Every parameter trains with
# dropout on (trainable: all), with the base run's AdamW settings and LR schedule continued where
# it stopped (optimizer: base: the fine-tune's lr / weight_decay below are not used), no guidance
# (g = None, no ψ_η). Its E_η is computed from the |η| of the AEM it would have had (same `aem:`),
# so it trains as long as the GUIDES arm. For the attribution arm with GUIDES' trainable
# parameters (φ frozen) see control_frozen_bc_transformer_cpu.yaml.
#   guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/guidance/control_bc_transformer_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --model.base_ckpt runs/.../last.ckpt
model:
  class_path: guides_pl.guidance.finetune.GuidanceFinetune
  init_args:
    base_ckpt: runs/lift_bc_transformer/checkpoints/last.ckpt
    guidance: none
    trainable: all
    optimizer: base
    aem: {d_aem: 8, n_heads: 2}     # only counted, for the schedule
    min_epochs: 5
    eta_budget: 0.05
    epoch_every_n_steps: base

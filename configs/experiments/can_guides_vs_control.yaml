# Control vs GUIDES on PickPlaceCan, plus the four ablations, from one base checkpoint (CPU scale).
#
# Prerequisites (each command writes what the next one reads):
#   guides-pl collect --task PickPlaceCan --episodes 50 --out data/can_img.hdf5 --cameras agentview --image-size 32
#   guides-pl label --data data/can_img.hdf5
#   guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#                 --config configs/trainer/cpu.yaml --data.init_args.paths data/can_img.hdf5 \
#                 --trainer.max_epochs 40 --trainer.logger=CSVLogger --trainer.logger.save_dir=runs \
#                 --trainer.logger.name=can_bc_transformer --trainer.logger.version=base
#   guides-pl fit --config configs/instructor/tiny_can.yaml --data.init_args.data_path data/can_img.hdf5 \
#                 --trainer.max_epochs 4
# Base success measured on this data (20 rollouts each, `guides-pl evaluate --ckpt <ckpt> --episodes 20
# --workers 2 --horizon 400 --seed 1000`): E = 6 0/20, 16 3/20, 30 5/20, 40 14/20. The base below
# is `epoch=29.ckpt` (E = 30, 25%): mid-range with room above it (the 40-epoch run keeps
# epoch=9/19/29/39 checkpoints); the Instructor scored 0.750 validation verb accuracy.
#
#   guides-pl experiment --config configs/experiments/can_guides_vs_control.yaml
# writes runs/experiments/can_guides_vs_control/results.{json,md,png}.
#
# Every training arm starts from base_ckpt with the same data, optimizer and seeds; the control
# arm trains the GUIDES arm's E_η epochs. Every arm is rolled out on the same episode seeds
# (rollout.seed + i). Arms with `ablation:` are expanded by guides_pl.experiments.ablations.
name: can_guides_vs_control
description: BC-Transformer (CPU preset) on PickPlaceCan; GUIDES vs control vs ablations
base_ckpt: runs/can_bc_transformer/base/checkpoints/epoch=29.ckpt
output_dir: runs/experiments
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    paths: data/can_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    frame_stack: 10
    seq_length: 1
    batch_size: 100
    with_instructions: true
finetune:                       # GuidanceFinetune arguments shared by every training arm
  aem: {d_aem: 8, n_heads: 2}
  lr: 1.0e-4
  weight_decay: 0.01
  min_epochs: 5
  eta_budget: 0.05
trainer:                        # pl.Trainer arguments (max_epochs comes from E_η)
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
seeds: [0]
rollout:                        # guides_pl.evaluation.rollout.RolloutConfig
  n_episodes: 50
  horizon: 400                  # robomimic's Can horizon; the expert's limit too
  seed: 1000
  n_workers: 2
  startup_timeout_s: 1800          # generous: on a loaded machine a slow worker is not a failed
  episode_timeout_s: 1800          # episode (300 s startup killed every Reflector worker at load 14)
rollout_policy:                 # guides_pl.guidance.rollout_policy.from_spec options (all arms)
  source: instructor
  instructor: {checkpoint: runs/instructor/tiny_can, camera: agentview}
  tau_sim: 0.95
  gate_reference: last_query    # compare with the frame of the last query: catches slow drift at 20 Hz
  gate: auto                    # CLIP when clip_model is set and loads, else frozen φ features
  clip_model: null
  image_size: 32
arms:
  - {name: base, kind: base, description: "base checkpoint, no fine-tune"}
  # The seed's control (Methods: a base of 900 epochs "continued training for an additional 100
  # epochs ... with and without GUIDES"): the base run goes on, every parameter trains, dropout
  # on, with the base run's optimizer and LR schedule (constant lr 1e-4, weight decay 0.01: the
  # base preset's). Here the base has E = 30 epochs and every fine-tune arm E_η epochs (the
  # GUIDES arm's: PAC rule, clamped to min_epochs), so this arm is a base run of 30 + E_η
  # epochs; the seed's ratio E_η / E is 100 / 900, ours is larger because min_epochs clamps E_η
  # up (a base this short is far from converged).
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base continues training (all parameters, base optimizer)"
  # Attribution: exactly the GUIDES arm's trainable parameters (φ frozen, D trains), optimizer and
  # epochs, and g = None: GUIDES - control_frozen is what ψ_η and g add.
  - {name: control_frozen, guidance: none, description: "GUIDES' trainable parameters (φ frozen), no guidance"}
  - {name: guides, description: "GUIDES: frozen φ, D + ψ_η on φ(x) + g"}
  # g at the other injection point (policies/: inject_at); same data, epochs and |η|
  - {name: guides_tokens, finetune: {inject_at: tokens}, description: "GUIDES, g added to every frame's token before the GPT; D = GPT + GMM head"}
  # the hardest task gets the seed's third arm: GUIDES + Reflector
  - name: guides_reflector
    train_from: guides
    description: "GUIDES + Reflector (τ 0.9, top-3 from the execution log)"
    rollout: {reflector: {store: runs/memory/can.sqlite, tau: 0.9, k: 3, llm: template, embedder: minilm}}
  - {name: random_guidance, ablation: random_guidance}
  - {name: no_task, ablation: no_task}
  - {name: zero_shot_instructor, ablation: zero_shot_instructor, rollout: {instructor: {image_size: 32}}}
  - {name: oracle, ablation: oracle}  # source demo_oracle: the demos' stored labels (expert_oracle looks ahead)

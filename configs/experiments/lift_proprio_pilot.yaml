# Pilot for issue #17: does g change what the policy does when the instruction knows something
# the policy does not? Lift, where the policy sees proprioception only (EEF pose + gripper, no
# object pose) and the instruction names the phase and the direction to the cube (`label
# --directions`); the Instructor sees a 32x32 camera image + EEF + gripper, and the expert oracle
# sees the simulator. 7 arms from one converged base, 20 rollouts each on the same seeds.
#
#   guides-pl collect --task Lift --episodes 60 --out data/lift60_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/lift60_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/lift60_img.hdf5 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]' --trainer.max_epochs 40 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=lift_proprio --trainer.logger.version=base
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_lift.yaml --data.init_args.data_path data/lift60_img.hdf5 \
#       --trainer.max_epochs 6 --model.init_args.save_dir runs/instructor/tiny_lift_dir --trainer.default_root_dir runs/instructor/tiny_lift_dir
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/lift_proprio_pilot.yaml
#
# E = 40 epochs (val loss and success plateau: docs/results/pilot_leverage.md); every fine-tune
# arm trains E_eta = 4 epochs = 10% of E (the seed's 100/900 is 11%; the PAC rule's E_eta is
# smaller and is clamped up to min_epochs).
name: lift_proprio_pilot
description: "Lift, proprio-only BC-Transformer; instructions name phase + direction; seed's control, control_frozen, GUIDES at both injection points, Instructor vs expert oracle"
base_ckpt: runs/lift_proprio/base/checkpoints/last.ckpt
output_dir: runs/experiments
data:
  class_path: guides_pl.data.RobomimicDataModule
  init_args:
    paths: data/lift60_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
    frame_stack: 10
    seq_length: 1
    batch_size: 100
    with_instructions: true
finetune:
  aem: {d_aem: 8, n_heads: 2}
  lr: 1.0e-4
  weight_decay: 0.01
  min_epochs: 4
  eta_budget: 0.05
trainer:
  accelerator: cpu
  devices: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
seeds: [0]
rollout:
  n_episodes: 20
  horizon: 200
  seed: 1000
  n_workers: 2
  startup_timeout_s: 1800
  episode_timeout_s: 1800
rollout_policy:
  source: instructor
  instructor: {checkpoint: runs/instructor/tiny_lift_dir, camera: agentview}
  record_oracle_agreement: true   # the Instructor's on-policy accuracy, per step
  tau_sim: 0.95
  gate_reference: last_query
  gate: auto
  clip_model: null
  image_size: 32
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 40), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base continues training (all parameters, base optimizer)"
  - {name: control_frozen, guidance: none, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  - {name: guides, description: "GUIDES (inject_at transformer_output), Instructor"}
  - {name: guides_tokens, finetune: {inject_at: tokens}, description: "GUIDES (inject_at tokens), Instructor"}
  - name: guides_oracle
    train_from: guides
    description: "GUIDES (transformer_output), expert oracle every step"
    rollout: {source: expert_oracle}
  - name: guides_tokens_oracle
    train_from: guides_tokens
    description: "GUIDES (tokens), expert oracle every step"
    rollout: {source: expert_oracle}
  # issue #17 item 6: psi at 10x the rate, no weight decay on psi (the arms' benchmark doubled the
  # action change under a shuffled instruction with it), rolled out with the expert oracle
  - name: guides_tokens_psi10_oracle
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES (tokens, psi lr 1e-3, no psi decay), expert oracle every step"
    rollout: {source: expert_oracle}

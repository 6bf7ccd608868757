# Issue 18's headline, Lift: a blind base policy (proprioception only: EEF pose + gripper, no
# object pose) trained to convergence on 40 demos; an Instructor that sees the 32x32 camera and was
# trained on every demo of all three headline tasks (60 Lift + 80 StackNarrow + 80 PickPlaceCanNarrow
# = 220 demos, 5.5x this policy's); instructions name the phase and the direction to the object
# (`label --directions`). StackNarrow / PickPlaceCanNarrow: robosuite's Stack / PickPlaceCan with the
# objects' start confined to Lift's +-3 cm (guides_pl/envs/variants.py), so that a blind policy is
# mid-range. Every fine-tune arm trains 10% of the base's E = 50 epochs (5); 3 training seeds x 50
# episode seeds per arm, the same episode seeds for every arm (paired statistics).
# Run in one working folder (docs/results/headline.md lists the whole sequence):
#   guides-pl collect --task Lift --episodes 60 --out data/lift60_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/lift60_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/lift60_img.hdf5 --data.init_args.max_train_demos 40 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]' --trainer.max_epochs 50 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=lift --trainer.logger.version=base
#   python benchmarks/convergence.py --run runs/lift/base/checkpoints --points 5 --episodes 20 --horizon 200 \
#       --seed 2000 --workers 2 --data data/lift60_img.hdf5 --out runs/lift/convergence
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml   (once, for all three tasks)
#   (DAgger arm) the two commands in the header of configs/instructor/dagger_headline_lift.yaml
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_lift.yaml
#   guides-pl analyze headline runs/experiments/headline_lift/results.json
#   guides-pl analyze sweep runs/experiments/headline_lift/results.json --out docs/results/headline_lift_sweep
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_lift.yaml
__base__: headline_base.yaml
name: headline_lift
description: "Lift, blind BC-Transformer (40 demos, E = 50), Instructor on 220 demos of 3 tasks; seed's control, control_frozen, GUIDES, expert oracle, random, accuracy sweep"
base_ckpt: runs/lift/base/checkpoints/last.ckpt
data:
  init_args:
    paths: data/lift60_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
    max_train_demos: 40
rollout:
  horizon: 200
rollout_policy:
  agreement_every: 4              # the Instructor's agreement on every 4th step (each record costs one oracle look-ahead)
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 50), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 5 more epochs (all parameters, base optimizer)"
  - {name: control_frozen, guidance: none, finetune: {inject_at: tokens}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 60 demos of the file, where the policy got 40): "what if the Instructor's knowledge were
  # given to the policy directly". Reported beside the seed's control, not instead of it.
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 60 demos of the task (40 the policy's + 20 only the Instructor saw)"
  # GUIDES at the seed's split (phi = observation encoders + token embedding, frozen; D = GPT + GMM
  # head) with psi at 10x the rate: the shipped recipe (configs/guidance/guides_bc_transformer_cpu.yaml)
  - name: guides
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES (inject_at tokens, psi lr 1e-3), Instructor"
  # DAgger where the Instructor's on-policy accuracy was lowest (Lift): the same GUIDES weights,
  # queried with an Instructor also trained on the base policy's own states labeled by the expert
  # oracle (configs/instructor/dagger_headline_lift.yaml)
  - name: guides_dagger
    train_from: guides
    description: "GUIDES checkpoint, DAgger Instructor (+ 40 relabeled base-policy rollouts)"
    rollout: {instructor: {checkpoint: runs/instructor/tiny_headline_dagger_lift}}
  # the reference: the expert oracle (the demos' expert style, recovering after a drop) asked at
  # every planning step, no gate: the upper bound on what a right instruction is worth
  - name: expert_oracle_fresh
    train_from: guides
    description: "GUIDES checkpoint, the expert oracle asked at every planning step (no gate)"
    rollout: {source: expert_oracle, oracle: {every_step: true}}
  # the same oracle on the Instructor's query budget: asked only when the similarity gate asks
  - name: expert_oracle
    train_from: guides
    description: "GUIDES checkpoint, the expert oracle answers the gate's queries (the Instructor's budget)"
    rollout: {source: expert_oracle}
  - name: random_guidance
    train_from: guides
    description: "GUIDES checkpoint, a random label of the task's vocabulary at each query"
    rollout: {source: random, record_oracle_agreement: false}
  # instruction-accuracy sweep on the fresh oracle: its answer replaced by a wrong label with probability p
  - {name: oracle_p10, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.1}}
  - {name: oracle_p25, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.25}}
  - {name: oracle_p50, train_from: guides, rollout: {source: expert_oracle, oracle: {every_step: true}, corrupt_p: 0.5}}

# The Lift headline (issues 18 and 30): a blind base policy (proprioception only: EEF pose +
# gripper, no object pose) trained on 40 of 60 demos for E = 150 epochs; an Instructor that sees
# the 32x32 camera, trained on all 60 demos of the task (the 3-task Instructor of issue 18,
# tiny_headline.yaml, is for the three-task run); instructions name the phase and the direction to
# the object (`label --directions`). Every fine-tune arm trains 10% of E (15 epochs); 3 training
# seeds x 50 test episodes (7000-7049), the same episodes for every arm (paired statistics).
# Selection apart from testing (guides_pl/experiments/selection.py): E was read off the
# convergence curve on selection episodes 2000-2019, and where g enters (the GUIDES arm's recipe)
# was chosen by headline_lift_selection.yaml on episodes 2000-2029. Results and the full
# sequence: docs/results/headline_clean.md. Run in one working folder:
#   guides-pl collect --task Lift --episodes 60 --out data/lift60_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/lift60_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/lift60_img.hdf5 --data.init_args.max_train_demos 40 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]' --trainer.max_epochs 150 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=lift --trainer.logger.version=base
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml --data.init_args.data_path='[data/lift60_img.hdf5]' \
#       --model.init_args.save_dir runs/instructor/tiny_headline_lift --trainer.default_root_dir runs/instructor/tiny_headline_lift \
#       --trainer.max_epochs 20
#   guides-pl relabel-rollouts --ckpt runs/lift/base/checkpoints/epoch=149.ckpt --like data/lift60_img.hdf5 --episodes 40 \
#       --seed 5000 --horizon 200 --camera agentview --image-size 32 --workers 2 --out data/lift_dagger40.hdf5
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/dagger_headline_lift.yaml   # the guides_dagger arm's Instructor
#   C=runs/lift/base/checkpoints; python benchmarks/convergence.py --ckpt $C/epoch=39.ckpt --ckpt $C/epoch=49.ckpt \
#       --ckpt $C/epoch=79.ckpt --ckpt $C/epoch=99.ckpt --ckpt $C/epoch=119.ckpt --ckpt $C/epoch=149.ckpt \
#       --episodes 20 --horizon 200 --seed 2000 --workers 2 --data data/lift60_img.hdf5 --out runs/lift/convergence
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_lift_selection.yaml
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_lift.yaml
#   guides-pl analyze headline runs/experiments/headline_lift/results.json
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_lift.yaml
__base__: headline_base.yaml
name: headline_lift
description: "Lift, blind BC-Transformer (40 demos, E = 150), Instructor on the task's 60 demos; seed's control, control_frozen, control_more_data, GUIDES, expert oracle (fresh, gated), random, accuracy sweep"
base_ckpt: runs/lift/base/checkpoints/epoch=149.ckpt
data:
  init_args:
    paths: data/lift60_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]
    max_train_demos: 40
rollout:
  horizon: 200
finetune:
  min_epochs: 15                  # 10% of E = 150 (the PAC rule's 4.3% of E is 6.5)
rollout_policy:
  instructor: {checkpoint: runs/instructor/tiny_headline_lift}
  agreement_every: 10             # the Instructor's agreement on every 10th step (each record costs one oracle look-ahead)
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 50), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 5 more epochs (all parameters, base optimizer)"
  - {name: control_frozen, guidance: none, finetune: {inject_at: null}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 60 demos of the file, where the policy got 40): "what if the Instructor's knowledge were
  # given to the policy directly". Reported beside the seed's control, not instead of it.
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 60 demos of the task (40 the policy's + 20 only the Instructor saw)"
  # GUIDES with the recipe headline_lift_selection.yaml chose on selection episodes 2000-2029
  # (17/30 against 13/30 for g at the tokens, psi at 10x): g at the transformer output (phi =
  # observation encoders + GPT, frozen; D = the GMM head), psi at D's rate
  - name: guides
    finetune: {inject_at: null, aem_lr: null, aem_weight_decay: null}
    description: "GUIDES (g at the transformer output, psi at D's rate), Instructor"
  # DAgger where the Instructor's on-policy accuracy was lowest (Lift): the same GUIDES weights,
  # queried with an Instructor also trained on the base policy's own states labeled by the expert
  # oracle, in the demos' expert style drawn per episode (configs/instructor/dagger_headline_lift.yaml)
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

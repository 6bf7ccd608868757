# Issue 18's headline, PickPlaceCanNarrow: a base policy that sees the object pose (EEF pose +
# gripper + robosuite's object-state) but is given few demos, 15 of 80; an Instructor that sees
# the 32x32 camera and was trained on every demo of all three headline tasks (60 Lift + 80
# StackNarrow + 80 PickPlaceCanNarrow = 220 demos: 80 of this task, 5.3x this policy's).
# The gap here is data, not sight: a blind can policy is not mid-range (40 demos: 0-20%, 80 demos:
# 0-30%, falling to 5% at E = 50; docs/results/headline_blind.md), so this task limits demos as
# the issue suggests for PickPlaceCan (10-15). Instructions name the phase and the direction to
# the object (`label --directions`). PickPlaceCanNarrow: the can's start confined to Lift's +-3 cm
# (guides_pl/envs/variants.py). Every fine-tune arm trains 10% of the base's E = 50 epochs (5);
# 3 training seeds x 50 test episode seeds (7000-7049) per arm, the same episode seeds for every arm.
# Run in one working folder (docs/results/headline_blind.md lists the whole sequence):
#   guides-pl collect --task PickPlaceCanNarrow --episodes 80 --out data/cann80_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/cann80_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/cann80_img.hdf5 --data.init_args.max_train_demos 15 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]' --trainer.max_epochs 50 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=can15 --trainer.logger.version=base
#   python benchmarks/convergence.py --run runs/can15/base/checkpoints --points 5 --episodes 20 --horizon 400 \
#       --seed 2000 --workers 2 --data data/cann80_img.hdf5 --out runs/can15/convergence
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml   (once, for all three tasks)
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_can.yaml --arms base control guides
#   (DAgger arm, from the guides arm's seed-0 checkpoint) the two commands in the header of
#       configs/instructor/dagger_headline_can.yaml
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_can.yaml
#   guides-pl analyze headline runs/experiments/headline_can/results.json
#   guides-pl analyze sweep runs/experiments/headline_can/results.json --out docs/results/headline_can_sweep
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_can.yaml
__base__: headline_base.yaml
name: headline_can
description: "PickPlaceCanNarrow, BC-Transformer with object pose (15 demos, E = 50), Instructor on 220 demos of 3 tasks; seed's control, control_frozen, GUIDES, expert oracle, random, accuracy sweep"
base_ckpt: runs/can15/base/checkpoints/last.ckpt
data:
  init_args:
    paths: data/cann80_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    max_train_demos: 15
rollout:
  horizon: 400
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 50), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 5 more epochs (all parameters, base optimizer)"
  - {name: control_frozen, guidance: none, finetune: {inject_at: tokens}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 80 demos of the file, where the policy got 15): "what if the Instructor's knowledge were
  # given to the policy directly". Reported beside the seed's control, not instead of it.
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 80 demos of the task (15 the policy's + 65 only the Instructor saw)"
  # GUIDES at the seed's split (phi = observation encoders + token embedding, frozen; D = GPT + GMM
  # head) with psi at 10x the rate: issue 18's recipe, not yet re-chosen on this task's selection
  # episodes (the Lift headline's selection moved the shipped recipe to g at the transformer output)
  - name: guides
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES (inject_at tokens, psi lr 1e-3), Instructor"
  # DAgger on the guided policy's states: the same GUIDES weights, queried with an Instructor also
  # trained on 30 GUIDES rollouts labeled by the expert oracle (configs/instructor/dagger_headline_can.yaml)
  - name: guides_dagger
    train_from: guides
    description: "GUIDES checkpoint, DAgger Instructor (+ 30 relabeled guided rollouts)"
    rollout: {instructor: {checkpoint: runs/instructor/tiny_headline_dagger_can}}
  # GUIDES + Reflector; tau = the Instructor's 20% confidence quantile on held-out demo frames (not
  # episodes), so that it fires on ~1 answer in 5
  - name: guides_reflector
    train_from: guides
    description: "GUIDES + Reflector (template LLM, MiniLM retrieval from the execution log)"
    rollout: {reflector: {store: runs/memory/headline_can.sqlite, tau: {quantile: 0.2, data: [data/cann80_img.hdf5]}, k: 3, llm: template, embedder: minilm}}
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

# Issue 18's headline, StackNarrow: a base policy that sees the object pose (EEF pose + gripper +
# robosuite's object-state) trained on 40 of 80 demos to E = 100 (its validation loss flattens at
# E = 90-100: -23.14, -23.12; success over epochs 60-100: 40/35/5/10/25%, 20 rollouts each); an
# Instructor that sees the 32x32 camera and was trained on every demo of all three headline tasks
# (60 Lift + 80 StackNarrow + 80 PickPlaceCanNarrow = 220 demos, 5.5x this policy's, 2x of this
# task). The gap here is data, not sight: neither a blind (0-5%) nor a partly blind base (sees cubeA,
# not cubeB: 0-30%) is mid-range (docs/results/headline_blind.md). Instructions name the phase and
# the direction to the object (`label --directions`). StackNarrow: robosuite's Stack with the cubes'
# start confined to Lift's +-3 cm (guides_pl/envs/variants.py). Every fine-tune arm trains 10% of
# the base's E = 100 epochs (10); 3 training seeds x 50 test episode seeds (7000-7049) per arm, the same episode
# seeds for every arm (paired statistics).
# Run in one working folder (docs/results/headline_blind.md lists the whole sequence):
#   guides-pl collect --task StackNarrow --episodes 80 --out data/stackn80_img.hdf5 --cameras agentview --image-size 32 --workers 2
#   guides-pl label --data data/stackn80_img.hdf5 --directions
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/data/lift_lowdim.yaml --config configs/policy/bc_transformer_cpu.yaml \
#       --config configs/trainer/cpu.yaml --data.init_args.paths data/stackn80_img.hdf5 --data.init_args.max_train_demos 40 \
#       --data.init_args.obs_keys='[robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]' --trainer.max_epochs 100 \
#       --trainer.logger=CSVLogger --trainer.logger.save_dir=runs --trainer.logger.name=stackfs --trainer.logger.version=base
#   python benchmarks/convergence.py --run runs/stackfs/base/checkpoints --points 10 --episodes 20 --horizon 300 \
#       --seed 2000 --workers 2 --data data/stackn80_img.hdf5 --out runs/stackfs/convergence
#   OMP_NUM_THREADS=1 guides-pl fit --config configs/instructor/tiny_headline.yaml   (once, for all three tasks)
#   OMP_NUM_THREADS=1 guides-pl experiment --config configs/experiments/headline_stack.yaml
#   guides-pl analyze headline runs/experiments/headline_stack/results.json
#   guides-pl analyze sweep runs/experiments/headline_stack/results.json --out docs/results/headline_stack_sweep
# Composed with headline_base.yaml (`__base__` below: what the three headline tasks share; this
# file's keys override it, mappings merge key by key, lists replace); the composed config:
#   guides-pl experiment --print_config --config configs/experiments/headline_stack.yaml
__base__: headline_base.yaml
name: headline_stack
description: "StackNarrow, BC-Transformer with object pose (40 demos, E = 100), Instructor on 220 demos of 3 tasks; seed's control, control_frozen, GUIDES, expert oracle, random, accuracy sweep"
base_ckpt: runs/stackfs/base/checkpoints/last.ckpt
data:
  init_args:
    paths: data/stackn80_img.hdf5
    obs_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object]
    max_train_demos: 40
finetune:
  min_epochs: 10
rollout:
  horizon: 300
arms:
  - {name: base, kind: base, description: "base checkpoint (E = 100), no fine-tune"}
  - name: control
    guidance: none
    finetune: {trainable: all, optimizer: base}
    description: "seed's control: the base trains 10 more epochs (all parameters, base optimizer)"
  - {name: control_frozen, guidance: none, finetune: {inject_at: tokens}, description: "GUIDES' trainable parameters (phi frozen), no guidance"}
  # the skeptic's arm: the seed's control given the Instructor's extra demos of this task as data
  # (all 80 demos of the file, where the policy got 40): "what if the Instructor's knowledge were
  # given to the policy directly". Reported beside the seed's control, not instead of it.
  - name: control_more_data
    guidance: none
    finetune: {trainable: all, optimizer: base}
    data: {init_args: {max_train_demos: null}}
    description: "seed's control on all 80 demos of the task (40 the policy's + 40 only the Instructor saw)"
  # GUIDES at the seed's split (phi = observation encoders + token embedding, frozen; D = GPT + GMM
  # head) with psi at 10x the rate: issue 18's recipe, not yet re-chosen on this task's selection
  # episodes (the Lift headline's selection moved the shipped recipe to g at the transformer output)
  - name: guides
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES (inject_at tokens, psi lr 1e-3), Instructor"
  # GUIDES + Reflector; tau = the Instructor's 20% confidence quantile on held-out demo frames (not
  # episodes), so that it fires on ~1 answer in 5
  - name: guides_reflector
    train_from: guides
    description: "GUIDES + Reflector (template LLM, MiniLM retrieval from the execution log)"
    rollout: {reflector: {store: runs/memory/headline_stack.sqlite, tau: {quantile: 0.2, data: [data/stackn80_img.hdf5]}, k: 3, llm: template, embedder: minilm}}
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

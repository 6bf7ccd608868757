# A contrast beside the Lift headline, not a choice (it runs on the test episodes, after the
# recipe was fixed by headline_lift_selection.yaml): the recipe the selection did not pick (g at
# the tokens, psi at 10x D's rate), where g moves the action by ~20% of its norm, queried by the
# Instructor and by the expert oracle at every planning step. Does a right instruction help a
# policy that reads it? Training seed 0, test episodes 7000-7049 (paired with the headline's arms).
#   guides-pl experiment --config configs/experiments/headline_lift_tokens_contrast.yaml
__base__: headline_lift.yaml
name: headline_lift_tokens_contrast
description: "Lift: g at the tokens (the recipe not selected), Instructor vs fresh expert oracle; a contrast on the test episodes"
seeds: [0]
arms:
  - name: guides_tokens
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "GUIDES, g at the tokens, psi lr 1e-3 without decay; the Instructor"
  - name: guides_tokens_oracle_fresh
    train_from: guides_tokens
    rollout: {source: expert_oracle, oracle: {every_step: true}}
    description: "the same weights, the expert oracle asked at every planning step"

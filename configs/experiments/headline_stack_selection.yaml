# The recipe of the stack headline's GUIDES arm, chosen on selection episodes (issue 30, item 3):
# where g enters (the tokens, psi at 10x D's rate without decay: issue 18's recipe; or the
# transformer output, psi at D's rate: the shipped recipe since the Lift selection) is decided
# here, on episodes 2000-2029 of one training seed, and the headline (headline_stack.yaml, test
# episodes 7000+) uses the winner for guides and control_frozen. Rule (fixed before the run): the
# arm with more successes wins; a tie keeps the shipped recipe (the transformer output).
#   guides-pl experiment --config configs/experiments/headline_stack_selection.yaml
# `purpose: selection` refuses test-range episodes (guides_pl/experiments/selection.py).
__base__: headline_stack.yaml
name: headline_stack_selection
purpose: selection
description: "StackNarrow: where g enters, chosen on selection episodes 2000-2029 (1 training seed, the Instructor)"
seeds: [0]
rollout:
  n_episodes: 30
  seed: 2000
rollout_policy:
  record_oracle_agreement: false
arms:
  - name: guides_tokens
    finetune: {inject_at: tokens, aem_lr: 1.0e-3, aem_weight_decay: 0.0}
    description: "g at the tokens, psi lr 1e-3 without decay (issue 18's recipe)"
  - name: guides_output
    finetune: {inject_at: null, aem_lr: null, aem_weight_decay: null}
    description: "g at the transformer output, psi at D's rate (the shipped recipe)"

# The guidance options the Lift headline's GUIDES arm was rolled out with (its rollouts.json
# `policy.options`, less the on-policy agreement recording, which restores the env after each
# look-ahead and does not change an action):
#   guides-pl evaluate --ckpt zoo:lift-blind-bct-guides::model_zoo/cards/lift-blind-bct-guides.options.yaml \
#       --episodes 50 --seed 7000 --horizon 200 --workers 2
source: instructor
instructor: {checkpoint: "zoo:lift-blind-instructor-tiny", camera: agentview}
tau_sim: 0.95
gate: auto
gate_reference: last_query
clip_model: null
image_size: 32

# The guidance options the stack headline's GUIDES arm was rolled out with (its rollouts.json
# `policy.options`, less the on-policy agreement recording, which restores the env after each
# look-ahead and does not change an action):
#   guides-pl evaluate --ckpt zoo:stack40-bct-guides::model_zoo/cards/stack40-bct-guides.options.yaml \
#       --episodes 50 --seed 7000 --horizon 300 --workers 2
source: instructor
instructor: {checkpoint: "zoo:stack40-instructor-tiny-raug", camera: agentview}
tau_sim: 0.95
gate: auto
gate_reference: last_query
clip_model: null
image_size: 32

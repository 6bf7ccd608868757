# The guides_dagger arm's guidance options (configs/experiments/headline_lift.yaml): the Lift
# headline's GUIDES options with the DAgger Instructor; with the GUIDES weights of training seed 0:
#   guides-pl evaluate --ckpt zoo:lift-blind-bct-guides::model_zoo/cards/lift-blind-instructor-tiny-dagger.options.yaml \
#       --episodes 50 --seed 7000 --horizon 200 --workers 2
source: instructor
instructor: {checkpoint: "zoo:lift-blind-instructor-tiny-dagger", camera: agentview}
tau_sim: 0.95
gate: auto
gate_reference: last_query
clip_model: null
image_size: 32

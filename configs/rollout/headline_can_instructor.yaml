# The guided rollout options of configs/experiments/headline_can.yaml's GUIDES arm (its
# rollout_policy plus the dataset), for `guides-pl relabel-rollouts --entry guided --options`:
# the policy the DAgger round relabels is the one the headline evaluates.
source: instructor
instructor: {checkpoint: runs/instructor/tiny_headline, camera: agentview}
dataset: [data/cann80_img.hdf5]
oracle: {every_step: false, check_restore: false}
tau_sim: 0.95
gate_reference: last_query
gate: auto
clip_model: null
image_size: 32

kind: generator
format_version: 1
config:
  bps_dim: 4096
  latent_dim: 5
  hidden_width: 256
  block_width: 512
  num_joints: 12
metadata:
  distance_losses: true
  distance_target: chamfer
  latent_samples: 16
  pull_back_distance: 0.0
  dataset: datasets/sim_train
  split: train
  views_paired_by_pose: true
  epoch: 15
  trainer: gan
  seed: 0
  stored_as: float16

kind: evaluator
format_version: 1
config:
  bps_dim: 4096
  hidden_width: 256
  block_width: 512
  dropout: 0.3
metadata:
  dataset: datasets/sim_train
  split: train
  views_paired_by_pose: true
  epoch: 30
  trainer: evaluator
  seed: 0
  stored_as: float16

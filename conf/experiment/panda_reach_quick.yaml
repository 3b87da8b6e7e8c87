# @package _global_
# panda_reach at a size that runs in seconds.
defaults:
  - panda_reach
  - _self_
name: panda_reach_quick
controller:
  num_samples: 32
sweep:
  beta: [10.0]
  sigma2: [0.0, 1.0e-3]
  trials: 2
  steps: 4

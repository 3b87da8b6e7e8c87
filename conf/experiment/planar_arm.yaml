# @package _global_
# The planar arm's route choice against β and σ² (importance sampling by default; controller=svmpc
# with controller.num_particles=8 controller.iterations=300): success, collision and opening rates.
defaults:
  - override /setup: planar_arm
  - override /controller: importance_sampling
name: planar_arm
controller:
  num_samples: 512
sweep:
  beta: [10.0, 100.0, 1000.0]
  beta_logspace: null
  include_inf: true
  sigma2: [0.0, 0.001, 0.01]
  trials: 20
bound_trials: 64

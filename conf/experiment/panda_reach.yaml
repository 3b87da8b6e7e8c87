# @package _global_
# The Panda's reach against β and σ² (joint-encoder error): receding-horizon importance sampling
# with warm start (MPPI's weighted mean, K = 500) over 120 steps (3.6 s); controller=svmpc for
# SV-MPC (controller.backend=compiled: 3× eager's speed after a first command of minutes).
# Success, collision and final-distance columns.
defaults:
  - override /setup: panda_reach
  - override /controller: importance_sampling
name: panda_reach
controller:
  num_samples: 500
  mode: mean
  warm_start: true
sweep:
  beta: [10.0, 100.0, 300.0]
  beta_logspace: null
  include_inf: true
  sigma2: [0.0, 1.0e-4, 1.0e-3]
  trials: 20
  steps: 120
bound_trials: 64

# @package _global_
# paper_quadrotor at a size that runs in seconds.
defaults:
  - paper_quadrotor
  - _self_
name: paper_quadrotor_quick
controller:
  num_particles: 4
  iterations: 20
  backend: eager            # building a faster engine takes longer than this size runs
sweep:
  beta_logspace: {start: 3.0, stop: 6.0, num: 2}
  sigma2: [0.0, 4.0]
  trials: 4

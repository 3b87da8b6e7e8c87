# @package _global_
# LQBR on a Kalman estimate of the paper's linearised quadrotor measured in y, z and θ (noise
# σ² diag(scale) there, the velocities unobserved): exact and Monte-Carlo online cost, bounds, β*.
# The same sweep with error=gaussian is the paper's additive model; scripts/kalman_study.py
# compares the two exactly over a fine β grid.
defaults:
  - override /setup: linear_quadrotor
  - override /controller: lqbr
  - override /sweep: paper_linear
  - override /error: kalman
name: kalman_linear
setup:
  floor: 1.0e-11
sweep:
  sigma2: [0.01, 1.0, 4.0, 9.0]

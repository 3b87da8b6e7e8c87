# The paper's linear grid: β ∈ 10^linspace(1, 2.7, 50) and ∞ (LQR), σ² ∈ {0, 1, 4, 9}, 1000 trials.
defaults:
  - base_sweep
  - _self_
beta_logspace: {start: 1.0, stop: 2.7, num: 50}
include_inf: true
sigma2: [0.0, 1.0, 4.0, 9.0]
trials: 1000
seed: 0

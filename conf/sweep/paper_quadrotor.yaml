# β ∈ {0} ∪ 10^linspace(3, 6, 30) ∪ {∞}; σ² = s² for s ∈ {0, 1, 2, 3} (with error.scale = v²).
defaults:
  - base_sweep
  - _self_
beta_logspace: {start: 3.0, stop: 6.0, num: 30}
include_zero: true
include_inf: true
sigma2: [0.0, 1.0, 4.0, 9.0]
trials: 100
seed: 0

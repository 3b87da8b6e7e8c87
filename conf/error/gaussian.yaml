# x̂ = x + N(0, σ² diag(scale)); scale defaults to the system's error_scale, σ² to sweep.sigma2.
defaults:
  - base_error
  - _self_
name: gaussian
sigma2: null
scale: null

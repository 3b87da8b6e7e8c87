# A Kalman filter in the loop (linear systems): y = x[measured] + v, v ~ N(0, σ² diag(scale[measured])),
# the controller sees the filter's mean; the filter's prior is x₀'s distribution. σ² (sweep.sigma2)
# must be positive. process_noise w adds N(0, w·I) to the plant and to the filter's model.
defaults:
  - base_error
  - _self_
name: kalman
measured: [0, 1, 2]
process_noise: null

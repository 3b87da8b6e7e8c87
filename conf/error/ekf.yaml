# An extended Kalman filter in the loop (any system; Jacobians by autograd): y = x[measured] + v,
# v ~ N(0, σ² diag(scale[measured])), the controller sees the filter's mean. The exact analytics
# and bounds are skipped (no closed form). process_noise w adds N(0, w·I) to the plant and model.
defaults:
  - base_error
  - _self_
name: ekf
measured: [0, 1, 2]
process_noise: null

# An extended Kalman filter in the loop (any system; Jacobians by autograd): y = x[measured] + v,
# v ~ N(0, σ² diag(scale[measured])). The exact analytics and bounds are skipped (no closed form).
_target_: torchbr.experiments.kalman.measurement_filter
measured: [0, 1, 2]
extended: true

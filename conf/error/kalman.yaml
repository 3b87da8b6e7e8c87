# A Kalman filter in the loop (linear systems): y = x[measured] + v, v ~ N(0, σ² diag(scale[measured])),
# the controller sees the filter's mean; the filter's prior is x₀'s distribution and its model's
# process noise the set-up's (setup.process_noise). σ² (sweep.sigma2) must be positive.
_target_: torchbr.experiments.kalman.measurement_filter
measured: [0, 1, 2]
extended: false

# x̂ = x + N(0, σ² diag(scale)); scale defaults to the set-up's error_scale, σ² to sweep.sigma2
# (error.sigma2=X fixes this job's σ² to X).
_target_: torchbr.GaussianError

# The paper code's noise: one standard-normal sequence ξ (T, n) that every trial meets,
# x̂_t = x_t + √σ²·√scale·ξ_t (torchbr.ReplayError.one_draw); scale defaults to the set-up's
# error_scale, σ² to sweep.sigma2. The exact analytics and bounds (independent errors) are skipped.
_target_: torchbr.ReplayError.one_draw
seed: 2

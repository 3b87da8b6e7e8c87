# Finite-horizon LQR (the β = ∞ reference; no β: it runs once). Needs a linear-quadratic problem.
_target_: torchbr.LQR

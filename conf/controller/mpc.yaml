# Gradient (shooting) MPC from the cost's u_ref (hover): the β = ∞ baseline (no β: it runs once).
_target_: torchbr.GradientMPC
iterations: 2000
lr: 0.1
optimizer: adam

# Gradient (shooting) MPC from the hover sequence: the β = ∞ baseline.
defaults:
  - base_controller
  - _self_
name: mpc
iterations: 2000
lr: 0.1
optimizer: adam

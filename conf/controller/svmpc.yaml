# The paper's SV-MPC: 16 particles, 2000 Adam steps at lr 0.1, ∞-norm clip 1, median bandwidth.
defaults:
  - base_controller
  - _self_
name: svmpc
num_particles: 16
iterations: 2000
lr: 0.1
clip: 1.0
bandwidth: median
optimizer: adam

# @package _global_
# The paper's linear table: exact and Monte-Carlo online cost of LQBR (β = ∞ is LQR), bounds, β*.
defaults:
  - override /setup: linear_quadrotor
  - override /controller: lqbr
  - override /sweep: paper_linear
name: paper_linear
# The paper code's prior: an absolute variance floor of 1e-11 (torchbr.policies.prior.PAPER_FLOOR)
# on every step's input covariance, kept when another setup=... is chosen.
# setup.floor=null gives the minimal prior (only the jitter the Cholesky factorisation needs).
setup:
  floor: 1.0e-11

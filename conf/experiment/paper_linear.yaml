# @package _global_
# The paper's linear table: exact and Monte-Carlo online cost of LQBR (β = ∞ is LQR), bounds, β*.
defaults:
  - override /system: linear_quadrotor
  - override /controller: lqbr
  - override /sweep: paper_linear
name: paper_linear

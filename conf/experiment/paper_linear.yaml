# @package _global_
# The paper's linear table: exact and Monte-Carlo online cost of LQBR (β = ∞ is LQR), bounds, β*.
# The set-up carries the paper code's prior (variance floor 1e-11); setup.floor=null gives the
# minimal prior (only the jitter the Cholesky factorisation needs).
defaults:
  - override /setup: paper_linear
  - override /controller: lqbr
  - override /sweep: paper_linear
name: paper_linear

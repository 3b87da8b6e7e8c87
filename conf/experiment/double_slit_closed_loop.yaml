# @package _global_
# The double slit offline and in closed loop (receding-horizon IS) under position-estimation error.
defaults:
  - double_slit
  - _self_
name: double_slit_closed_loop
task:
  closed_loop: true

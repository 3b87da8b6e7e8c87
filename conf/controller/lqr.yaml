defaults:
  - base_controller
  - _self_
name: lqr

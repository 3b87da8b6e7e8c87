defaults:
  - base_controller
  - _self_
name: importance_sampling
num_samples: 1024
mode: sample

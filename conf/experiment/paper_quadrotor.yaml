# @package _global_
# The paper's nonlinear experiment: SV-MPC on the mass = inertia = 1 quadrotor, noise std s·v.
defaults:
  - override /system: quadrotor_paper
  - override /controller: svmpc
  - override /sweep: paper_quadrotor
name: paper_quadrotor
dtype: float32
error:
  scale: [0.0625, 0.0625, 0.01, 0.0625, 0.0625, 0.01]
# The compiled fused SV-MPC iteration (several times faster; compiles once per job, about a minute).
controller:
  compile: true

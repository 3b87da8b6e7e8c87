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
# SV-MPC as the C++ kernel (CPU, the fastest there; built once per machine).
# On a GPU use controller.compile=inductor.
controller:
  compile: native
# controller.variant=paper runs exactly what the paper's code runs (padded particles, rescaling
# clip, median over all P² distances); the default is this package's SV-MPC.

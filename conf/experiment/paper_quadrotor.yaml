# @package _global_
# The paper's nonlinear experiment: SV-MPC on the mass = inertia = 1 quadrotor, noise std s·v.
defaults:
  - override /setup: quadrotor_paper
  - override /controller: svmpc
  - override /sweep: paper_quadrotor
name: paper_quadrotor
dtype: float32
error:
  scale: [0.0625, 0.0625, 0.01, 0.0625, 0.0625, 0.01]
# SV-MPC on the fastest engine that serves the device: the C++ kernel on a CPU, torch.compile on a GPU.
controller:
  backend: auto
# controller.variant=paper runs exactly what the paper's code runs (padded particles, rescaling
# clip, median over all P² distances); the default is this package's SV-MPC.

# The quadrotor the paper's SV-MPC code ran: mass = inertia = 1, Q = I, R = 0.1 I, Qf = 100 I.
defaults:
  - base_system
  - _self_
name: quadrotor_paper
dynamics: nonlinear
mass: 1.0
inertia: 1.0
q: 1.0
r: 0.1
qf: 100.0

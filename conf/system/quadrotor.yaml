# Crazyflie 2.0 planar quadrotor, nonlinear (explicit Euler), cost about hover.
defaults:
  - base_system
  - _self_
name: quadrotor
dynamics: nonlinear
mass: 0.03
inertia: 1.43e-5
q: 0.1
r: 0.01
qf: 10.0

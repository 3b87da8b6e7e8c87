# Crazyflie 2.0 planar quadrotor, linearised about hover (deviation coordinates).
defaults:
  - base_system
  - _self_
name: linear_quadrotor
dynamics: linearized
mass: 0.03
inertia: 1.43e-5
q: 0.1
r: 0.01
qf: 10.0

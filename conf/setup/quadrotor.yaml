# The Crazyflie 2.0 planar quadrotor, nonlinear (explicit Euler), cost about hover; its
# linearisation serves the LQ controllers and their exact columns.
_target_: torchbr.experiments.paper_setups.quadrotor_setup
dynamics: nonlinear
mass: 0.03
inertia: 1.43e-5
q: 0.1
r: 0.01
qf: 10.0
horizon: 12
floor: null

# The Crazyflie 2.0 planar quadrotor, nonlinear (explicit Euler), cost about hover; its
# linearisation serves the LQ controllers and their exact columns. Other arguments as for
# setup=linear_quadrotor (torchbr.experiments.paper_setups.quadrotor_setup).
_target_: torchbr.experiments.paper_setups.quadrotor_setup
dynamics: nonlinear

# The quadrotor the paper's SV-MPC code ran: mass = inertia = 1, Q = I, R = 0.1 I, Qf = 100 I.
_target_: torchbr.experiments.paper_setups.quadrotor_setup
dynamics: nonlinear
mass: 1.0
inertia: 1.0
q: 1.0
r: 0.1
qf: 100.0
horizon: 12
floor: null

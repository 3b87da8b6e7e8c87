# The quadrotor the paper's SV-MPC code ran: mass = inertia = 1, Q = I, R = 0.1 I, Qf = 100 I
# (torchbr.experiments.paper_setups.paper_quadrotor; setup.floor=1e-11 for a variance floor).
_target_: torchbr.experiments.paper_setups.paper_quadrotor

# The Crazyflie 2.0 planar quadrotor linearised about hover (deviation coordinates): LQ, so every
# controller runs on it and the LQ controllers have exact columns.
_target_: torchbr.experiments.paper_setups.quadrotor_setup
dynamics: linearized
mass: 0.03
inertia: 1.43e-5
q: 0.1
r: 0.01
qf: 10.0
horizon: 12
floor: null          # the prior's variance floor; the paper's code: 1e-11

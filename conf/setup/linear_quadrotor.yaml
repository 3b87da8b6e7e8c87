# The Crazyflie 2.0 planar quadrotor linearised about hover (deviation coordinates): LQ, so every
# controller runs on it and the LQ controllers have exact columns. Its other arguments (mass,
# inertia, dt, q, r, qf, horizon, x0_mean, x0_std, error_scale, floor, process_noise) keep the
# defaults of torchbr.experiments.paper_setups.quadrotor_setup, the paper's; set any with setup.KEY=V.
_target_: torchbr.experiments.paper_setups.quadrotor_setup
dynamics: linearized

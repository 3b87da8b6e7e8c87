# The Franka Panda (7 joints, pytorch-kinematics) reaching around two spheres, joint-velocity
# control at dt 0.03; per-trial metrics: success (flange within 2 cm at the end), collision.
_target_: torchbr.experiments.panda_reach.panda_setup
horizon: 30
prior_std: 0.15
velocity_noise: 0.02
weight: 5000.0

# The 3-link planar arm (pytorch-kinematics) reaching behind a wall with a narrow and a wide opening,
# joint-velocity control; per-trial metrics: success, collision and the opening each trial took.
_target_: torchbr.experiments.planar_arm.arm_setup
horizon: 20
prior_std: 1.0

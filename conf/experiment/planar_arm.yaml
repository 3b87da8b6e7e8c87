# @package _global_
# The planar arm's route choice against β and σ² (importance sampling by default; params.controller=svmpc).
# params.* is torchbr.experiments.planar_arm.RunnerSettings.
defaults:
  - /params: planar_arm
name: planar_arm
task: planar_arm

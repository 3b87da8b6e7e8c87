# @package _global_
# The planar arm's route choice against β and σ² (SV-MPC by default; arm.controller=importance_sampling).
name: planar_arm
task: planar_arm

# @package _global_
# The planar arm's route choice against β and σ² (importance sampling by default; arm.controller=svmpc).
name: planar_arm
task: planar_arm

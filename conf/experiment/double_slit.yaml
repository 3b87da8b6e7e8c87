# @package _global_
# The paper's double slit offline (Fig. 1): prior roll-outs until task.successes reach the goal.
# task.* are the arguments of torchbr.experiments.double_slit.runner_task.
defaults:
  - override /controller: null
  - override /error: null
name: double_slit
task:
  _target_: torchbr.experiments.double_slit.runner_task
  successes: 2000
  betas: [0.0, 1.0, 2.0, 4.0, 8.0, 16.0]

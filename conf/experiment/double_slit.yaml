# @package _global_
# The paper's double slit offline (Fig. 1): prior roll-outs until task.successes reach the goal.
# task.* are the arguments of torchbr.experiments.double_slit.runner_task (its defaults: β ∈ {0, 1, 2,
# 4, 8, 16}, the endpoint goal rule, seed 0), for instance task.successes=100 task.betas=[0,8].
defaults:
  - override /controller: null
  - override /error: null
name: double_slit
task:
  _target_: torchbr.experiments.double_slit.runner_task
  successes: 2000

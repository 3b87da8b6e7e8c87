# @package _global_
# The paper's double slit offline (Fig. 1): prior roll-outs until params.successes reach the goal.
# params.* is torchbr.experiments.double_slit.RunnerSettings.
defaults:
  - /params: double_slit
name: double_slit
task: double_slit

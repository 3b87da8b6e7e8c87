# @package _global_
# The paper's double slit offline (Fig. 1): prior roll-outs until double_slit.successes reach the goal.
name: double_slit
task: double_slit

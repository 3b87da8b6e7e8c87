# The paper's linear experiment: the linearised Crazyflie with the paper code's prior, whose input
# variances have an absolute floor of 1e-11 (torchbr.experiments.paper_setups.paper_linear);
# setup.floor=null gives the minimal prior (only the jitter the Cholesky factorisation needs).
_target_: torchbr.experiments.paper_setups.paper_linear

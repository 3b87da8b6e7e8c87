"""The paper's nonlinear SV-MPC experiment: ``python scripts/paper_quadrotor.py [OVERRIDES]`` is
``torchbr experiment=paper_quadrotor [OVERRIDES]``, for instance ``error=shared`` (one noise
sequence for every trial, as the paper's code), ``controller.variant=paper`` or ``controller=mpc``
(the gradient-MPC baseline); ``--help`` lists the options."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main(experiment="paper_quadrotor")

"""The paper's nonlinear SV-MPC experiment: ``python scripts/paper_quadrotor.py --help``."""

from torchbr.experiments.paper_quadrotor import main

if __name__ == "__main__":
    main()

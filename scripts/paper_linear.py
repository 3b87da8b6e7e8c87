"""The paper's linear-quadrotor table: ``python scripts/paper_linear.py --help``."""

from torchbr.experiments.paper_linear import main

if __name__ == "__main__":
    main()

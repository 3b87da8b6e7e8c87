"""LQBR on a Kalman estimate of the paper's linearised quadrotor: ``python scripts/kalman_study.py --help``."""

from torchbr.experiments.kalman import main

if __name__ == "__main__":
    main()

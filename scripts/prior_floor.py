"""The prior-floor study of the paper's linear result: ``python scripts/prior_floor.py --help``."""

from torchbr.experiments.prior_floor import main

if __name__ == "__main__":
    main()

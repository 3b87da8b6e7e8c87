"""The planar arm's route choice against β under estimation error: ``python scripts/planar_arm.py --help``."""

from torchbr.experiments.planar_arm import main

if __name__ == "__main__":
    main()

"""Where the theorem's bound beats a trivial one: ``python scripts/vacuity.py --help``."""

from torchbr.experiments.vacuity import main

if __name__ == "__main__":
    main()

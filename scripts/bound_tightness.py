"""The bound beside the true ΔJ: ``python scripts/bound_tightness.py --help``."""

from torchbr.experiments.tightness import main

if __name__ == "__main__":
    main()

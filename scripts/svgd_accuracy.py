"""SV-MPC's particles against the exact Gibbs measure: ``python scripts/svgd_accuracy.py --help``."""

from torchbr.experiments.svgd_accuracy import main

if __name__ == "__main__":
    main()

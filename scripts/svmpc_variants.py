"""The paper code's SV-MPC against this package's: ``python scripts/svmpc_variants.py --help``."""

from torchbr.experiments.svmpc_variants import main

if __name__ == "__main__":
    main()

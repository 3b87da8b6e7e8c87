"""The paper's double slit offline (Fig. 1): ``python scripts/double_slit.py --help``."""

from torchbr.experiments.double_slit import main

if __name__ == "__main__":
    main()

"""The experiment runner, same as the ``torchbr`` command: ``python scripts/run.py experiment=paper_linear``."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main()

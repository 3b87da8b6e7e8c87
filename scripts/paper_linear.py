"""The paper's linear table: ``python scripts/paper_linear.py [OVERRIDES]`` is
``torchbr experiment=paper_linear [OVERRIDES]`` (``--help`` lists them)."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main(experiment="paper_linear")

"""The Panda's reach against β under joint-encoder error: ``python scripts/panda_reach.py
[OVERRIDES]`` is ``torchbr experiment=panda_reach [OVERRIDES]``, for instance ``controller=svmpc
controller.backend=eager`` (``--help`` lists the options)."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main(experiment="panda_reach")

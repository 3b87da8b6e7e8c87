"""The planar arm's route choice against β under estimation error: ``python scripts/planar_arm.py
[OVERRIDES]`` is ``torchbr experiment=planar_arm [OVERRIDES]``, for instance ``controller=svmpc``
(``--help`` lists the options)."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main(experiment="planar_arm")

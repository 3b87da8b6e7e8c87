"""The paper's double slit (Fig. 1): ``python scripts/double_slit.py [OVERRIDES]`` is
``torchbr experiment=double_slit [OVERRIDES]``, for instance ``task.successes=100``, and with
``experiment=double_slit_closed_loop`` the closed loop too (``--help`` lists the options)."""

from torchbr.runner.app import main

if __name__ == "__main__":
    main(experiment="double_slit")

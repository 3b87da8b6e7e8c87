"""The torchbr command in a subprocess, as the CLI tests run it, and a job in this process."""

from __future__ import annotations

import os
import subprocess
import sys

APP = (sys.executable, "-m", "torchbr.runner.app")


def run_cli(*args, cwd=None, env=None, exe=APP) -> subprocess.CompletedProcess:
    """``exe`` (the app by default) with ``args``, Hydra's short errors, ``env`` added, 10 minutes at most."""
    full = {**os.environ, "HYDRA_FULL_ERROR": "0", **(env or {})}
    return subprocess.run([*exe, *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=full)


def run_here(*args):
    """A job as ``torchbr ARGS`` runs it, in this process (:func:`torchbr.runner.run`): for tests of
    what a job computes and writes rather than of the command itself (each process start costs
    seconds). ``experiment=`` and ``hydra.run.dir=`` among ``args`` pick the preset and folder."""
    from torchbr.runner import run

    experiment, out_dir, overrides = "paper_linear", None, []
    for arg in args:
        key, _, value = arg.partition("=")
        if key == "experiment":
            experiment = value
        elif key == "hydra.run.dir":
            out_dir = value
        else:
            overrides.append(arg)
    return run(experiment, *overrides, out_dir=out_dir)

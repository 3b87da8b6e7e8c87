"""The torchbr command in a subprocess, as the CLI tests run it."""

from __future__ import annotations

import os
import subprocess
import sys

APP = (sys.executable, "-m", "torchbr.runner.app")


def run_cli(*args, cwd=None, env=None, exe=APP) -> subprocess.CompletedProcess:
    """``exe`` (the app by default) with ``args``, Hydra's short errors, ``env`` added, 10 minutes at most."""
    full = {**os.environ, "HYDRA_FULL_ERROR": "0", **(env or {})}
    return subprocess.run([*exe, *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=full)

"""Regenerate the README's TensorBoard screenshot: the default preset's job, TensorBoard over its
outputs/ folder, and the README's view of it in headless Chromium (the code path of
tests/test_tensorboard.py).

    python scripts/tensorboard_screenshot.py [--out docs/tensorboard.png] [--trials 1000]
"""

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from torchbr.runner import tensorboard_view as view


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/tensorboard.png"))
    parser.add_argument("--trials", type=int, default=1000)
    args = parser.parse_args(argv)
    out = args.out.resolve()
    with tempfile.TemporaryDirectory() as folder:
        trials = [] if args.trials == 1000 else [f"sweep.trials={args.trials}"]  # the preset's: make run's folder
        command = [sys.executable, "-m", "torchbr.runner.app", *trials, "progress=false"]
        subprocess.run(command, cwd=folder, check=True)
        with view.serve(Path(folder) / "outputs") as base:
            view.screenshot(view.view_url(base, svg=True), out, size=(1400, 950))
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()

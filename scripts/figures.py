"""The README gallery: each figure made by its experiment's own command, copied to docs/gallery/.

    python scripts/figures.py [--only NAME ...] [--quick] [--out docs/gallery] [--list]

Every entry runs the experiment script shown by ``--list`` (the command that regenerates that
figure by itself) into a temporary folder and copies the figure to ``--out/NAME.png``.
``--quick`` runs each at its smallest size, for a first look and for the tests; the committed
gallery is made without it.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from torchbr.experiments import (
    double_slit,
    paper_linear,
    paper_quadrotor,
    planar_arm,
    prior_floor,
    svmpc_variants,
    tightness,
)


@dataclass
class Figure:
    """One gallery figure: the experiment's ``main``, its arguments (``{tmp}`` is the output
    folder), quick arguments, and the file it writes there."""

    script: str
    main: Callable[[list[str]], None]
    argv: list[str]
    quick_argv: list[str]
    produces: str

    def command(self, quick: bool = False) -> str:
        args = " ".join(self.quick_argv if quick else self.argv).replace("{tmp}", "OUT")
        return f"python scripts/{self.script} {args}"


NONLINEAR_BETAS = ["0", "1e3", "3e3", "1e4", "3e4", "1e5", "1e6", "inf"]

GALLERY = {
    "fig2_linear": Figure(
        "paper_linear.py",
        paper_linear.main,
        ["--plot", "{tmp}/fig.png"],
        ["--trials", "100", "--betas", "10", "--plot", "{tmp}/fig.png"],
        "fig.png",
    ),
    "prior_floor": Figure(
        "prior_floor.py", prior_floor.main, ["--out", "{tmp}"], ["--out", "{tmp}"], "floor_study.png"
    ),
    "fig2_nonlinear": Figure(
        "paper_quadrotor.py",
        paper_quadrotor.main,
        ["--trials", "10", "--betas", *NONLINEAR_BETAS, "--backend", "auto", "--plot", "{tmp}/fig.png"],
        ["--quick", "--plot", "{tmp}/fig.png"],
        "fig.png",
    ),
    "svmpc_variants": Figure(
        "svmpc_variants.py",
        svmpc_variants.main,
        ["--out", "{tmp}"],
        ["--quick", "--out", "{tmp}"],
        "svmpc_variants.png",
    ),
    "fig1_double_slit": Figure(
        "double_slit.py",
        double_slit.main,
        ["--out", "{tmp}"],
        ["--successes", "40", "--betas", "0", "8", "--out", "{tmp}"],
        "figure1.png",
    ),
    "bound_tightness": Figure(
        "bound_tightness.py", tightness.main, ["--out", "{tmp}"], ["--trials", "256", "--out", "{tmp}"], "tightness.png"
    ),
    "planar_arm": Figure(
        "planar_arm.py", planar_arm.main, ["--out", "{tmp}"], ["--quick", "--out", "{tmp}"], "arm.png"
    ),
}


def make(name: str, out: Path, quick: bool = False) -> Path:
    """Run the figure's experiment into a temporary folder; copy its figure to ``out/name.png``."""
    figure = GALLERY[name]
    with tempfile.TemporaryDirectory() as tmp:
        figure.main([a.replace("{tmp}", tmp) for a in (figure.quick_argv if quick else figure.argv)])
        out.mkdir(parents=True, exist_ok=True)
        return Path(shutil.copyfile(Path(tmp) / figure.produces, out / f"{name}.png"))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=list(GALLERY), default=list(GALLERY))
    parser.add_argument("--quick", action="store_true", help="each experiment at its smallest size")
    parser.add_argument("--out", type=Path, default=Path("docs/gallery"))
    parser.add_argument("--list", action="store_true", help="print each figure's own command and stop")
    args = parser.parse_args(argv)
    for name in args.only:
        if args.list:
            print(f"{name}: {GALLERY[name].command(args.quick)}  (then OUT/{GALLERY[name].produces})")
            continue
        start = time.perf_counter()
        path = make(name, args.out, args.quick)
        print(f"== {name}: wrote {path} in {time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()

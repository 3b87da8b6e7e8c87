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

from torchbr.experiments import prior_floor, svmpc_variants, tightness


@dataclass
class Figure:
    """One gallery figure: its script, the arguments (``{tmp}`` is the output folder) and quick
    arguments, and the file it writes there. A script that is a runner preset (``experiment``) takes
    overrides and writes into ``hydra.run.dir``; a study's script takes its ``main``'s options."""

    script: str
    argv: list[str]
    quick_argv: list[str]
    produces: str
    experiment: str | None = None
    main: Callable[[list[str]], None] | None = None

    def command(self, quick: bool = False) -> str:
        args = list(self.quick_argv if quick else self.argv)
        args += ["hydra.run.dir=OUT"] if self.experiment else []
        return f"python scripts/{self.script} {' '.join(args)}".replace("{tmp}", "OUT")

    def make(self, tmp: str, quick: bool = False) -> None:
        args = [a.replace("{tmp}", tmp) for a in (self.quick_argv if quick else self.argv)]
        if self.experiment is None:
            self.main(args)
            return
        from torchbr.runner import run

        run(self.experiment, *args, out_dir=tmp)


NONLINEAR_BETAS = "sweep.beta=[1e3,3e3,1e4,3e4,1e5,1e6]"
SMALL_SVMPC = ["sweep.trials=4", "sweep.sigma2=[0.0,4.0]", "controller.num_particles=4", "controller.iterations=30"]

GALLERY = {
    "fig2_linear": Figure(
        "paper_linear.py",
        [],
        ["sweep.trials=100", "sweep.beta_logspace.num=10"],
        "exact_cost_vs_beta.png",
        experiment="paper_linear",
    ),
    "prior_floor": Figure(
        "prior_floor.py", ["--out", "{tmp}"], ["--out", "{tmp}"], "floor_study.png", main=prior_floor.main
    ),
    "fig2_nonlinear": Figure(
        "paper_quadrotor.py",
        ["sweep.trials=10", NONLINEAR_BETAS, "sweep.beta_logspace=null", "bounds=false"],
        [*SMALL_SVMPC, "sweep.beta=[1e4]", "sweep.beta_logspace=null", "bounds=false"],
        "cost_vs_beta.png",
        experiment="paper_quadrotor",
    ),
    "svmpc_variants": Figure(
        "svmpc_variants.py",
        ["--out", "{tmp}"],
        ["--quick", "--out", "{tmp}"],
        "svmpc_variants.png",
        main=svmpc_variants.main,
    ),
    "fig1_double_slit": Figure(
        "double_slit.py", [], ["task.successes=40", "task.betas=[0.0,8.0]"], "figure1.png", experiment="double_slit"
    ),
    "bound_tightness": Figure(
        "bound_tightness.py",
        ["--out", "{tmp}"],
        ["--trials", "256", "--out", "{tmp}"],
        "tightness.png",
        main=tightness.main,
    ),
    "planar_arm": Figure(
        "planar_arm.py",
        [],
        ["sweep.trials=2", "controller.num_samples=32", "bounds=false"],
        "planar_arm.png",
        experiment="planar_arm",
    ),
}


def make(name: str, out: Path, quick: bool = False) -> Path:
    """Run the figure's experiment into a temporary folder; copy its figure to ``out/name.png``."""
    figure = GALLERY[name]
    with tempfile.TemporaryDirectory() as tmp:
        figure.make(tmp, quick)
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

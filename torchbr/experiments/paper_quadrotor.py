"""The paper's nonlinear experiment: SV-MPC on the planar quadrotor over β and noise level s.

Run ``python scripts/paper_quadrotor.py --quick`` for a small size, without ``--quick`` for the
paper's (16 particles × 2000 Adam steps, 100 trials); ``--help`` lists the options.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError, ReplayError
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.files import atomic_write_csv, atomic_write_text, json_text
from torchbr.plots import pyplot, save_figure
from torchbr.policies.gradient_mpc import GradientMPC
from torchbr.policies.svgd import BACKENDS
from torchbr.policies.svmpc import SVMPC, VARIANTS
from torchbr.setup import Setup


@dataclass
class QuadrotorConfig:
    """Sizes of the experiment; the defaults are the paper's code's."""

    betas: list[float] = field(default_factory=lambda: [0.0] + torch.logspace(3, 6, 30).tolist() + [math.inf])
    noise_levels: list[float] = field(default_factory=lambda: [0.0, 1.0, 2.0, 3.0])
    trials: int = 100
    particles: int = 16
    iterations: int = 2000
    lr: float = 0.1
    clip: float = 1.0
    baseline_iterations: int = 2000
    shared_noise: bool = False
    seed: int = 0
    backend: str = "eager"
    dtype: str = "float32"
    variant: str = "standard"

    @classmethod
    def quick(cls, **kw) -> "QuadrotorConfig":
        base = dict(
            betas=[0.0, 1e4, math.inf],
            noise_levels=[0.0, 2.0],
            trials=6,
            particles=4,
            iterations=30,
            baseline_iterations=30,
        )
        base.update(kw)
        return cls(**base)


@dataclass
class CostTable:
    """Total-cost statistics per (controller row, s): rows are the β grid, then GradientMPC."""

    labels: list[str]
    beta: list[float]
    noise_levels: list[float]
    mean: torch.Tensor
    std: torch.Tensor
    median: torch.Tensor
    se: torch.Tensor
    beta_star: list[float]
    seconds: float
    trials: int
    shared_noise: bool
    variant: str = "standard"

    @classmethod
    def from_rows(cls, rows: list[dict], seconds: float = math.nan) -> "CostTable":
        """The table back from its ``costs.csv`` rows (as read by :func:`torchbr.files.read_csv`)."""
        labels = list(dict.fromkeys(r["controller"] for r in rows))
        levels = list(dict.fromkeys(float(r["noise_std_scale"]) for r in rows))
        cell = {(r["controller"], float(r["noise_std_scale"])): r for r in rows}
        stat = lambda k: torch.tensor([[float(cell[c, s][k]) for s in levels] for c in labels])  # noqa: E731
        mean = stat("mean")
        beta = [float(cell[c, levels[0]]["beta"]) for c in labels]
        best = mean[:-1].argmin(0)
        first = rows[0]
        return cls(
            labels,
            beta,
            levels,
            mean,
            stat("std"),
            stat("median"),
            stat("se"),
            [beta[int(i)] for i in best],
            seconds,
            int(first["n_trials"]),
            str(first["shared_noise"]) == "True",
            first["variant"],
        )

    def rows(self):
        for i, label in enumerate(self.labels):
            for j, s in enumerate(self.noise_levels):
                yield {
                    "controller": label,
                    "variant": self.variant if i < len(self.labels) - 1 else "",
                    "shared_noise": self.shared_noise,
                    "beta": self.beta[i],
                    "noise_std_scale": s,
                    "mean": float(self.mean[i, j]),
                    "std": float(self.std[i, j]),
                    "median": float(self.median[i, j]),
                    "se": float(self.se[i, j]),
                    "n_trials": self.trials,
                }


def _stats(total: torch.Tensor):
    """mean, std, median, s.e. over the last (trial) dim."""
    n = total.shape[-1]
    return total.mean(-1), total.std(-1), total.median(-1).values, total.std(-1) / math.sqrt(n)


def run(config: QuadrotorConfig, setup: Setup | None = None) -> CostTable:
    """All (β, s, trial) SV-MPC closed loops in one batched simulation, then the GradientMPC baseline.

    Noise std s·v (variance s²·v²): independent per trial and step, or with ``shared_noise`` one
    sequence v·ξ (T, 6) replayed for every trial (:class:`~torchbr.ReplayError` with gain s), as the
    paper's code did."""
    dtype = getattr(torch, config.dtype)
    setup = setup or paper_quadrotor(dtype)
    problem = setup.problem
    s = torch.tensor(config.noise_levels, dtype=dtype)
    noise_seed = config.seed + 1
    if config.shared_noise:
        xi = torch.randn(problem.horizon, 6, dtype=dtype, generator=torch.Generator().manual_seed(config.seed + 2))
        error = ReplayError(setup.error_scale * xi, s)
    else:
        error = GaussianError(s**2, setup.error_scale**2)
    controller, baseline = _controllers(config, setup)
    start = time.perf_counter()
    x0 = sample_mvn(setup.x0, config.trials, torch.Generator().manual_seed(config.seed))
    totals = simulate(problem, controller, x0, error, torch.Generator().manual_seed(noise_seed)).total_cost  # (B, S, N)
    base = simulate(problem, baseline, x0, error, torch.Generator().manual_seed(noise_seed)).total_cost  # (S, N)
    seconds = time.perf_counter() - start
    stats = [torch.cat((a, b[None]), 0) for a, b in zip(_stats(totals), _stats(base))]
    best = stats[0][:-1].argmin(0)
    labels = [f"svmpc beta={b:g}" for b in config.betas] + ["gradient_mpc"]
    return CostTable(
        labels, list(config.betas) + [math.inf], list(config.noise_levels), *stats,
        [config.betas[int(i)] for i in best], seconds, config.trials, config.shared_noise, config.variant,
    )  # fmt: skip


def _controllers(config: QuadrotorConfig, setup: Setup) -> tuple[SVMPC, GradientMPC]:
    """SV-MPC over the (B, 1) β batch of ``config`` and the gradient-MPC baseline started at hover."""
    problem, dtype = setup.problem, getattr(torch, config.dtype)
    controller = SVMPC(
        problem,
        setup.prior,
        torch.tensor(config.betas, dtype=dtype)[:, None],
        num_particles=config.particles,
        iterations=config.iterations,
        lr=config.lr,
        optimizer="adam",
        bandwidth="median",
        clip=config.clip,
        backend=config.backend,
        variant=config.variant,
    )
    hover = problem.dynamics.hover_input(dtype).expand(problem.horizon, 2)
    return controller, GradientMPC(problem, iterations=config.baseline_iterations, lr=config.lr, init=hover)


def format_table(table: CostTable) -> str:
    head = f"{'controller':>24} " + " ".join(f"{'s=' + format(s, 'g'):>36}" for s in table.noise_levels)
    sub = f"{'':>24} " + " ".join(f"{'mean':>9} {'std':>8} {'median':>8} {'se':>8}" for _ in table.noise_levels)
    lines = [head, sub]
    for i, label in enumerate(table.labels):
        cells = [
            f"{table.mean[i, j]:9.4g} {table.std[i, j]:8.3g} {table.median[i, j]:8.4g} {table.se[i, j]:8.3g}"
            for j in range(len(table.noise_levels))
        ]
        lines.append(f"{label:>24} " + " ".join(cells))
    lines.append("")
    lines.append("beta* per s (grid argmin of the mean total cost over the SV-MPC rows):")
    for s, b in zip(table.noise_levels, table.beta_star):
        lines.append(f"  s={s:g}: beta*={b:g}")
    noise = (
        "ONE shared noise sequence for every trial (the paper code's behaviour)"
        if table.shared_noise
        else "independent noise per trial and step"
    )
    lines.append(f"SV-MPC variant {table.variant}; {table.trials} trials, {noise}; {table.seconds:.1f} s")
    return "\n".join(lines)


def save(table: CostTable, out: Path) -> None:
    """``costs.csv`` (one row per controller and s) and ``summary.json`` (β* and timing) in ``out``."""
    atomic_write_csv(out / "costs.csv", list(table.rows()))
    summary = {
        "beta_star": dict(zip(map(str, table.noise_levels), table.beta_star)),
        "seconds": table.seconds,
        "trials": table.trials,
        "shared_noise": table.shared_noise,
        "variant": table.variant,
    }
    atomic_write_text(out / "summary.json", json_text(summary))


def svmpc_cost_figure(tables: dict, path: Path, ncols: int | None = None) -> Path:
    """Mean total cost ± s.e. against β per noise level s, one panel per table (for instance
    independent against shared noise); the gradient-MPC baseline as dashed lines.

    ``tables`` maps a panel title to a :class:`torchbr.experiments.paper_quadrotor.CostTable`,
    whose last row is the baseline and whose β rows may include 0 and ∞ (drawn as the ends).
    ``ncols`` panels per row (default all in one row).
    """
    plt = pyplot()
    ncols = ncols or len(tables)
    nrows = math.ceil(len(tables) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.8 * nrows), dpi=110, sharey=True, squeeze=False)
    for ax, (title, table) in zip(axes.flat, tables.items()):
        betas = table.beta[:-1]
        xs = range(len(betas))
        for j, s in enumerate(table.noise_levels):
            line = ax.errorbar(xs, table.mean[:-1, j], yerr=table.se[:-1, j], marker="o", ms=3, label=f"s = {s:g}")
            ax.axhline(float(table.mean[-1, j]), ls="--", lw=0.8, color=line[0].get_color())
        step = max(1, len(betas) // 8)
        ax.set_xticks(list(xs)[::step], [f"{b:.3g}" for b in betas][::step], rotation=45, fontsize=7)
        if bool((table.mean > 0).all()):
            ax.set_yscale("log")
        ax.set_title(f"{title} ({table.trials} trials)", fontsize=9)
        ax.set_xlabel("β")
    for row in axes:
        row[0].set_ylabel("mean total cost ± s.e. (dashed: gradient MPC)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("SV-MPC on the nonlinear quadrotor (paper Fig. 2, right)", fontsize=10)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small size (seconds) for tests and a first look")
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--iterations", type=int, default=None, help="SV-MPC and baseline Adam steps")
    parser.add_argument(
        "--shared-noise", action="store_true", help="reuse one noise sequence for every trial, as the paper's code did"
    )
    parser.add_argument(
        "--backend",
        choices=list(BACKENDS),
        default="auto",
        help="SV-MPC's engine: auto (the default: the C++ kernel on a CPU, torch.compile on a GPU), eager, "
        "compiled or native",
    )
    parser.add_argument(
        "--variant",
        choices=list(VARIANTS),
        default="standard",
        help="standard (this package's SV-MPC) or paper (exactly what the paper's code runs)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--betas", type=float, nargs="+", default=None, help="the β grid (0 and inf allowed)")
    parser.add_argument("--out", type=Path, default=None, help="write costs.csv and summary.json here")
    parser.add_argument(
        "--plot", type=Path, default=None, help="also run the other noise mode and save both, side by side, to this PNG"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    overrides = {
        k: v for k, v in (("trials", args.trials), ("seed", args.seed), ("betas", args.betas)) if v is not None
    }
    if args.iterations is not None:
        overrides.update(iterations=args.iterations, baseline_iterations=args.iterations)
    overrides.update(shared_noise=args.shared_noise, backend=args.backend, variant=args.variant)
    config = QuadrotorConfig.quick(**overrides) if args.quick else QuadrotorConfig(**overrides)
    table = run(config)
    print(format_table(table))
    if args.out is not None:
        save(table, args.out)
        print(f"wrote {args.out / 'costs.csv'} and {args.out / 'summary.json'}")
    if args.plot is not None:
        other = run(replace(config, shared_noise=not config.shared_noise))
        independent, shared = (other, table) if config.shared_noise else (table, other)
        tables = {"independent noise": independent, "shared noise (paper code)": shared}
        print(f"wrote {svmpc_cost_figure(tables, args.plot)}")


if __name__ == "__main__":
    main()

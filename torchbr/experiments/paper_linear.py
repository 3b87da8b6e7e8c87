"""The paper's linear-quadrotor experiment: exact and Monte-Carlo online cost over β and σ².

Run ``python scripts/paper_linear.py`` (or ``torchbr-paper-linear``); ``--help`` lists options.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from torchbr.analytic import expected_cost
from torchbr.beta_star import BetaStar, exact_beta_star
from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import paper_linear
from torchbr.files import atomic_write_csv
from torchbr.plots import cost_against_beta
from torchbr.policies.lq import LQBR
from torchbr.policies.prior import PAPER_FLOOR
from torchbr.setup import Setup


@dataclass
class LinearTable:
    """Online costs over (β, σ²); the last β row is LQR (β = ∞).

    ``beta`` (B+1,), ``sigma2`` (S,), ``exact`` (B+1, S), ``mc_mean`` / ``mc_se`` (B+1, S) over
    ``trials`` closed loops, ``beta_star_grid`` the grid's range restricted β*, ``beta_star``
    the β* over the wide search range, ``seconds_exact`` the time of the exact table.
    """

    beta: torch.Tensor
    sigma2: torch.Tensor
    exact: torch.Tensor
    mc_mean: torch.Tensor
    mc_se: torch.Tensor
    trials: int
    beta_star_grid: BetaStar
    beta_star: BetaStar
    seconds_exact: float


def paper_beta_grid(num: int = 50, dtype=torch.float64) -> torch.Tensor:
    """β ∈ 10^linspace(1, 2.7, num), the paper's grid."""
    return 10.0 ** torch.linspace(1.0, 2.7, num, dtype=dtype)


def run(
    setup: Setup | None = None,
    beta: torch.Tensor | None = None,
    sigma2=(0.0, 1.0, 4.0, 9.0),
    trials: int = 1000,
    seed: int = 0,
) -> LinearTable:
    """Exact online cost and its Monte-Carlo estimate for every (β, σ²) in one batched call each."""
    setup = setup or paper_linear()
    problem, x0, prior = setup.problem, setup.x0, setup.prior
    dtype = problem.dynamics.A.dtype
    beta = paper_beta_grid(dtype=dtype) if beta is None else beta.to(dtype)
    beta = torch.cat((beta, torch.tensor([math.inf], dtype=dtype)))
    sigma2 = torch.as_tensor(sigma2, dtype=dtype)
    error = GaussianError(sigma2, setup.error_scale)

    start = time.perf_counter()
    policy = LQBR(problem, prior, beta[:, None])
    exact = expected_cost(problem, policy, x0, error)
    seconds = time.perf_counter() - start

    generator = torch.Generator(device=x0.mean.device).manual_seed(seed)
    states0 = sample_mvn(x0, trials, generator)
    total = simulate(problem, policy, states0, error, generator=generator).total_cost
    finite = beta[:-1]
    lo, hi = math.log10(float(finite.min())), math.log10(float(finite.max()))
    return LinearTable(
        beta,
        sigma2,
        exact,
        total.mean(-1),
        total.std(-1) / math.sqrt(trials),
        trials,
        exact_beta_star(problem, prior, x0, error, log10_range=(lo, hi), edges=(math.inf,)),
        exact_beta_star(problem, prior, x0, error),
        seconds,
    )


def format_table(table: LinearTable) -> str:
    """The table as text: one row per β, per σ² the exact cost and the MC mean ± s.e."""
    head = f"{'beta':>10} " + " ".join(f"{'sigma2=' + format(float(s), 'g'):>30}" for s in table.sigma2)
    sub = f"{'':>10} " + " ".join(f"{'exact':>12} {'MC mean ± se':>17}" for _ in table.sigma2)
    lines = [head, sub]
    for i, b in enumerate(table.beta.tolist()):
        name = "LQR (inf)" if math.isinf(b) else f"{b:.4g}"
        cells = [
            f"{table.exact[i, j]:12.6g} {table.mc_mean[i, j]:9.5g} ± {table.mc_se[i, j]:<6.3g}"
            for j in range(len(table.sigma2))
        ]
        lines.append(f"{name:>10} " + " ".join(cells))
    lines.append("")
    for label, star in (
        ("in the grid's range", table.beta_star_grid),
        ("over the wide range, 0 and inf", table.beta_star),
    ):
        lo, hi = star.log10_range
        lines.append(f"beta* {label} [10^{lo:g}, 10^{hi:g}] ({star.method}; inf: LQR is best, 0: the prior is best):")
        for s, b, c in zip(table.sigma2.tolist(), star.beta.tolist(), star.cost.tolist()):
            lines.append(f"  sigma2={s:g}: beta*={b:.6g}  online cost {c:.6g}")
    lines.append(
        f"exact {table.exact.shape[0]}x{table.exact.shape[1]} table in {table.seconds_exact * 1e3:.1f} ms; "
        f"Monte Carlo over {table.trials} trials per cell"
    )
    return "\n".join(lines)


def write_csv(table: LinearTable, path: Path) -> None:
    """One row per (β, σ²): beta, sigma2, cost_online_exact, cost_online, cost_online_se, n_trials."""
    atomic_write_csv(
        path,
        [
            {
                "beta": b,
                "sigma2": s,
                "cost_online_exact": table.exact[i, j].item(),
                "cost_online": table.mc_mean[i, j].item(),
                "cost_online_se": table.mc_se[i, j].item(),
                "n_trials": table.trials,
            }
            for i, b in enumerate(table.beta.tolist())
            for j, s in enumerate(table.sigma2.tolist())
        ],
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000, help="Monte-Carlo closed loops per cell")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--betas", type=int, default=50, help="number of grid points in 10^[1, 2.7]")
    parser.add_argument("--sigma2", type=float, nargs="+", default=[0.0, 1.0, 4.0, 9.0])
    parser.add_argument(
        "--floor",
        type=_floor,
        default=PAPER_FLOOR,
        help="the prior's absolute variance floor (default the paper code's 1e-11); "
        "'minimal' for only the jitter the Cholesky factorisation needs",
    )
    parser.add_argument("--csv", type=Path, default=None, help="also write the table to this CSV file")
    parser.add_argument(
        "--plot", type=Path, default=None, help="also save a figure of the exact online cost over a wide β range (PNG)"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    setup = paper_linear(floor=args.floor)
    table = run(setup, beta=paper_beta_grid(args.betas), sigma2=args.sigma2, trials=args.trials, seed=args.seed)
    print(f"prior: {'minimal (Cholesky jitter only)' if args.floor is None else f'variance floor {args.floor:g}'}")
    print(format_table(table))
    if args.csv is not None:
        write_csv(table, args.csv)
        print(f"wrote {args.csv}")
    if args.plot is not None:
        print(f"wrote {plot(table, args.plot, setup)}")


def _floor(text: str) -> float | None:
    """A ``--floor`` value: a non-negative number, or ``minimal``/``none`` for the minimal prior."""
    if text.lower() in ("minimal", "none", "null"):
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a non-negative finite variance or 'minimal', got {text!r}")
    return value


def plot(table: LinearTable, path: Path, setup: Setup | None = None) -> Path:
    """The exact online cost over 10^[-6, 12] for each σ², LQR lines, β* stars, the paper's grid."""
    setup = setup or paper_linear()
    wide = 10.0 ** torch.linspace(-6.0, 12.0, 361, dtype=table.beta.dtype)
    error = GaussianError(table.sigma2, setup.error_scale)
    cost = expected_cost(setup.problem, LQBR(setup.problem, setup.prior, wide[:, None]), setup.x0, error)
    finite = table.beta[:-1]
    return cost_against_beta(
        wide,
        table.sigma2,
        cost,
        table.exact[-1],
        table.beta_star,
        path,
        (float(finite.min()), float(finite.max())),
        "Paper's linearised quadrotor: exact online cost of LQBR",
    )


if __name__ == "__main__":
    main()

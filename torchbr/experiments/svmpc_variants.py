"""What decides the paper's nonlinear result: the two SV-MPC variants, shared and independent noise.

The paper code's SV-MPC against this package's, with shared and with independent noise, and both
against the exact Gibbs measure.

``python scripts/svmpc_variants.py [--trials N] [--out DIR]``:

1. the paper's nonlinear experiment (the runner's ``paper_quadrotor`` preset) for each SV-MPC
   variant ("standard", "paper") and noise mode (independent per trial and step, or one sequence
   replayed for every trial as the paper's code did, ``error=shared``), with the gradient-MPC
   baseline of each noise mode, every job in ``OUT/runs/<job>`` (a finished job is read back,
   not redone); mean ± s.e. per (β, s), β*, the β = ∞ and gradient-MPC baselines, in one table
   and one figure;
2. on the linearised quadrotor, where the Gibbs measure p_t(U)·exp(−βC_t(x̂, U)) is an exact
   Gaussian (:func:`torchbr.gibbs_sequence`), each variant's particles at the paper's settings
   against it at a few (x̂, t): how far their mean moved from the prior mean towards the Gibbs
   mean, and how dispersed they are relative to the Gibbs measure.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.experiments.paper_quadrotor import NOISE_MODES, CostTable, cost_table, svmpc_cost_figure
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.files import atomic_write_csv, atomic_write_text
from torchbr.inference import gibbs_discrepancy
from torchbr.policies.gibbs_sequence import gibbs_sequence
from torchbr.policies.lq import LQR
from torchbr.policies.svmpc import PAPER_PRIOR_JITTER, SVMPC, VARIANTS

BETAS = [0.0, 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6, math.inf]
NOISE_LEVELS = [0.0, 1.0, 2.0, 3.0]


@dataclass
class Sizes:
    """The runs' sizes: β grid (0 and ∞ allowed), noise levels s, trials, SV-MPC particles and Adam
    steps (the baseline's too)."""

    betas: list[float]
    noise_levels: list[float]
    trials: int
    particles: int = 16
    iterations: int = 2000

    def overrides(self) -> list[str]:
        """The runner's overrides shared by SV-MPC and the baseline."""
        finite = [b for b in self.betas if 0 < b < math.inf]
        return [
            f"sweep.beta=[{','.join(map(repr, finite))}]",
            "sweep.beta_logspace=null",
            f"sweep.include_zero={0.0 in self.betas}",
            f"sweep.sigma2=[{','.join(repr(s * s) for s in self.noise_levels)}]",
            f"sweep.trials={self.trials}",
            f"controller.iterations={self.iterations}",
            "bounds=false",
            "progress=false",
        ]


def run_all(sizes: Sizes, root: Path) -> dict[str, CostTable]:
    """Every (variant, noise mode) table: the runner's paper_quadrotor jobs of SV-MPC and of the
    gradient-MPC baseline in ``root`` (each job skipped where its folder already holds it)."""
    from torchbr.runner import run

    common = sizes.overrides()
    baselines = {
        noise: run("paper_quadrotor", "controller=mpc", f"error={option}", *common, out_dir=root / f"mpc_{noise}")
        for noise, option in NOISE_MODES.items()
    }
    tables = {}
    for variant in VARIANTS:
        for noise, option in NOISE_MODES.items():
            svmpc = run(
                "paper_quadrotor",
                f"controller.variant={variant}",
                f"controller.num_particles={sizes.particles}",
                f"error={option}",
                *common,
                out_dir=root / f"{variant}_{noise}",
            )
            tables[f"{variant}, {noise} noise"] = cost_table(svmpc, baselines[noise], variant=variant, noise=noise)
    return tables


def summarise(tables: dict[str, CostTable]) -> str:
    """Per run and noise level: β* with its mean ± s.e., β = ∞, gradient MPC, and whether β* beats
    β = ∞ by more than two standard errors of the difference."""
    lines = [
        f"{'run':>28} {'s':>3} {'beta*':>8} {'J(beta*)':>17} {'J(beta=inf)':>17} {'J(gradient MPC)':>17} "
        f"{'beta* better?':>14}"
    ]
    for name, t in tables.items():
        inf_row = t.beta.index(math.inf)
        for j, s in enumerate(t.noise_levels):
            i = t.beta.index(t.beta_star[j])
            gap = float(t.mean[inf_row, j] - t.mean[i, j])
            se = math.hypot(float(t.se[inf_row, j]), float(t.se[i, j]))
            verdict = "inf is best" if i == inf_row else ("yes" if gap > 2 * se else "within 2 s.e.")
            cell = lambda r: f"{float(t.mean[r, j]):8.4g} ± {float(t.se[r, j]):<6.3g}"  # noqa: E731
            lines.append(
                f"{name:>28} {s:3g} {t.beta_star[j]:8.3g} {cell(i):>17} {cell(inf_row):>17} "
                f"{cell(-1):>17} {verdict:>14}"
            )
    return "\n".join(lines)


@dataclass
class GibbsRow:
    variant: str
    t: int
    beta: float
    progress: float  # 1 − d(particle mean, Gibbs mean)/d(prior mean, Gibbs mean), Gibbs-whitened
    spread: float  # RMS whitened deviation of the particles from their mean (1: the Gibbs spread)
    std_ratio_thrust: float
    std_ratio_moment: float
    mean_first: tuple  # particle mean of u_t (thrust, moment), deviations from hover
    gibbs_first: tuple
    prior_first: tuple


def linearised_scene(t: int, noise_level: float = 2.0):
    """The linearised paper quadrotor (deviation coordinates), its SV-MPC prior, and the estimate
    at step t: the LQR closed loop's mean state from x₀'s mean, off by ``noise_level`` error
    standard deviations s·v with alternating signs (there the prior mean, the nominal LQR plan,
    is not the Gibbs mean)."""
    setup = paper_quadrotor()
    problem = setup.linear_problem
    hover = setup.problem.dynamics.hover_input(torch.float64)
    prior = MultivariateNormal(setup.prior.mean - hover, setup.prior.covariance_matrix)
    lqr = LQR(problem)
    x = setup.x0.mean.clone()
    for s in range(t):
        x = problem.dynamics(x, lqr(x, s))
    return problem, prior, x + noise_level * setup.error_scale * torch.tensor([1.0, -1.0] * 3, dtype=torch.float64)


def gibbs_comparison(
    *,
    betas=(1e3, 1e4, 1e5),
    times=(0, 6),
    repeats: int = 8,
    particles: int = 16,
    iterations: int = 2000,
    lr: float = 0.1,
    clip: float = 1.0,
    seed: int = 0,
    noise_level: float = 2.0,
) -> list[GibbsRow]:
    """Both variants' particles on the linearised quadrotor (:func:`linearised_scene`) against the
    exact Gibbs measure; ``repeats`` independent particle sets per β (a trial dim), pooled. Each
    variant is compared with the Gibbs measure of the prior it uses (the paper variant adds 1e-12
    to the prior's variances)."""
    beta = torch.tensor(betas, dtype=torch.float64)
    eye = torch.eye(2, dtype=torch.float64)
    rows = []
    for t in times:
        problem, base, x = linearised_scene(t, noise_level)
        jittered = MultivariateNormal(base.mean, base.covariance_matrix + PAPER_PRIOR_JITTER * eye)
        for variant in VARIANTS:
            prior = jittered if variant == "paper" else base
            svmpc = SVMPC(
                problem, base, beta, num_particles=particles, iterations=iterations, lr=lr, clip=clip, variant=variant
            )
            svmpc(x.expand(repeats, 1, 6), t, generator=torch.Generator().manual_seed(seed))
            U = svmpc.particles.flatten(-2).movedim(1, 0).flatten(1, 2)  # (B, R·P, D)
            target = gibbs_sequence(problem, prior, beta, x, t)
            fit = gibbs_discrepancy(U, target)
            L = target.scale_tril
            white = lambda v: torch.linalg.solve_triangular(L, v[..., None], upper=False)[..., 0]  # noqa: E731
            mean, prior_mean = U.mean(1), prior.mean[t:].flatten()
            progress = 1 - white(mean - target.mean).norm(dim=-1) / white(prior_mean - target.mean).norm(dim=-1)
            ratio = fit.variance_ratio[:, :2].sqrt()
            for i, b in enumerate(betas):
                rows.append(
                    GibbsRow(
                        variant,
                        t,
                        b,
                        float(progress[i]),
                        float(fit.whitened_spread[i]),
                        float(ratio[i, 0]),
                        float(ratio[i, 1]),
                        tuple(mean[i, :2].tolist()),
                        tuple(target.mean[i, :2].tolist()),
                        tuple(prior_mean[:2].tolist()),
                    )
                )
    return rows


def format_gibbs(rows: list[GibbsRow]) -> str:
    lines = [
        f"{'variant':>9} {'t':>2} {'beta':>7} {'progress':>9} {'spread':>8} {'std thrust':>11} {'std moment':>11}"
        f"   u_t mean (particles | Gibbs | prior)"
    ]
    for r in rows:
        fmt = lambda v: f"({v[0]:+.4f}, {v[1]:+.4f})"  # noqa: E731
        lines.append(
            f"{r.variant:>9} {r.t:2d} {r.beta:7.0e} {r.progress:9.3f} {r.spread:8.3g} "
            f"{r.std_ratio_thrust:11.3g} {r.std_ratio_moment:11.3g}   {fmt(r.mean_first)} | "
            f"{fmt(r.gibbs_first)} | {fmt(r.prior_first)}"
        )
    lines.append(
        "progress: 1 = the particles' mean is the Gibbs mean, 0 = still the prior mean (Gibbs-whitened "
        "distances over the whole remaining sequence); spread: RMS Gibbs-whitened deviation of the "
        "particles from their mean (1 = as spread as the Gibbs measure); std: the u_t coordinates' "
        "standard deviation over the Gibbs one"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--betas", type=float, nargs="+", default=BETAS)
    parser.add_argument("--iterations", type=int, default=2000, help="SV-MPC and baseline Adam steps")
    parser.add_argument("--repeats", type=int, default=8, help="independent particle sets per β in the Gibbs check")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes, for a first look and the tests (ignores --trials, --betas, --iterations)",
    )
    parser.add_argument("--out", type=Path, default=Path("outputs/svmpc_variants"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.quick:
        sizes = Sizes([0.0, 1e4, math.inf], [0.0, 2.0], trials=4, particles=4, iterations=30)
        gibbs_kw = dict(times=(6,), repeats=2, iterations=30, betas=(1e4,))
    else:
        sizes = Sizes(args.betas, NOISE_LEVELS, trials=args.trials, iterations=args.iterations)
        gibbs_kw = dict(repeats=args.repeats, iterations=args.iterations)
    tables = run_all(sizes, args.out / "runs")
    text = summarise(tables)
    atomic_write_csv(args.out / "costs.csv", [row for t in tables.values() for row in _rows(t)])
    gibbs = gibbs_comparison(**gibbs_kw)
    atomic_write_csv(args.out / "gibbs.csv", [vars(r) for r in gibbs])
    text += "\n\nOn the linearised quadrotor, against the exact Gibbs measure:\n" + format_gibbs(gibbs)
    print(text)
    atomic_write_text(args.out / "summary.txt", text + "\n")
    figure = svmpc_cost_figure(tables, args.out / "svmpc_variants.png", ncols=2)
    print(f"wrote {args.out / 'costs.csv'}, gibbs.csv, summary.txt and {figure}")


def _rows(table: CostTable) -> list[dict]:
    """costs.csv rows: per row of the table and noise level, its mean and s.e."""
    last = len(table.beta) - 1
    return [
        {
            "controller": "gradient_mpc" if i == last else "svmpc",
            "variant": "" if i == last else table.variant,
            "noise": table.noise,
            "beta": b,
            "noise_std_scale": s,
            "mean": float(table.mean[i, j]),
            "se": float(table.se[i, j]),
            "n_trials": table.trials,
        }
        for i, b in enumerate(table.beta)
        for j, s in enumerate(table.noise_levels)
    ]


if __name__ == "__main__":
    main()

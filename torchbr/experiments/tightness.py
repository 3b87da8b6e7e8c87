"""How tight is the theorem's bound? The bound beside the true ΔJ over β and σ².

Two cases: a single-step LQ problem, where ΔJ, the KL and the Lipschitz constants are exact and
only the expectation inside the bound is Monte Carlo, evaluated with Theorem 1; and the paper's
linear quadrotor (12 steps) with Theorem 2. ``python scripts/bound_tightness.py --help``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.bounds import BoundRecord, theorem_bound
from torchbr.costs import QuadraticCost
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import paper_linear
from torchbr.files import atomic_write_csv
from torchbr.plots import pyplot, save_figure
from torchbr.policies.lq import LQBR
from torchbr.problem import Problem
from torchbr.systems.linear import LinearSystem

F64 = torch.float64


def single_step_case():
    """A double integrator, one step: x' = Ax + Bu, Q = Qf = I, R = 0.1, prior N(0, 1)."""
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=F64)
    B = torch.tensor([[0.0], [0.1]], dtype=F64)
    problem = Problem(
        LinearSystem(A, B),
        QuadraticCost(torch.eye(2, dtype=F64), 0.1 * torch.eye(1, dtype=F64), torch.eye(2, dtype=F64)),
        1,
    )
    prior = MultivariateNormal(torch.zeros(1, 1, dtype=F64), torch.eye(1, dtype=F64)[None])
    x0 = MultivariateNormal(torch.tensor([1.0, 0.0], dtype=F64), 0.01 * torch.eye(2, dtype=F64))
    return problem, prior, x0, torch.ones(2, dtype=F64)


def study(num_trials: int = 4096, seed: int = 0) -> list[dict]:
    """Rows of (case, β, σ², ΔJ, log10 bound, γ, vacuous, log10 slack) for both cases."""
    problem, prior, x0, scale = single_step_case()
    paper = paper_linear()
    cases = (
        ("single-step LQ (Theorem 1)", problem, prior, x0, scale, "single", (-3, 3, 13), [1e-4, 1e-2, 1.0]),
        (
            "paper linear quadrotor (Theorem 2)",
            *(paper.problem, paper.prior, paper.x0, paper.error_scale),
            *("multi", (1.0, 2.7, 6), [1.0, 4.0, 9.0]),
        ),
    )
    rows = []
    for name, problem, prior, x0, scale, statement, log_beta, sigma2 in cases:
        beta = 10.0 ** torch.linspace(*log_beta, dtype=F64)
        error = GaussianError(torch.tensor(sigma2, dtype=F64), scale)
        policy = LQBR(problem, prior, beta[:, None])
        gen = torch.Generator().manual_seed(seed)
        rec = theorem_bound(
            problem, policy, prior, x0, error, statement=statement, num_trials=num_trials, generator=gen
        )
        rows += _rows(name, beta.tolist(), sigma2, rec)
    return rows


def _rows(name: str, beta: list[float], sigma2: list[float], rec: BoundRecord) -> list[dict]:
    """One row per (β, σ²) of a (B, S) bound record."""
    fields = ("delta_j", "log10_bound", "gamma", "vacuous", "kl", "log10_slack")
    return [
        {"case": name, "beta": b, "sigma2": s}
        | {f: (bool if f == "vacuous" else float)(getattr(rec, f)[i, j]) for f in fields}
        for i, b in enumerate(beta)
        for j, s in enumerate(sigma2)
    ]


def format_rows(rows: list[dict]) -> str:
    lines = [
        f"{'case':>36} {'beta':>9} {'sigma2':>7} {'delta_J':>11} {'log10 bound':>13} {'gamma':>7} "
        f"{'log10(bound/dJ)':>16}  verdict"
    ]
    for r in rows:
        verdict = (
            "vacuous (gamma >= 1)"
            if r["vacuous"]
            else (
                f"holds, stated w.p. >= {1 - r['gamma']:.2g}"
                if r["log10_bound"] >= math.log10(max(r["delta_j"], 1e-300))
                else "VIOLATED"
            )
        )
        lines.append(
            f"{r['case']:>36} {r['beta']:9.3g} {r['sigma2']:7.3g} {r['delta_j']:11.4g} "
            f"{r['log10_bound']:13.4g} {r['gamma']:7.3g} {r['log10_slack']:16.4g}  {verdict}"
        )
    return "\n".join(lines)


def tightness_figure(rows: list[dict], path: Path) -> Path:
    """Per case, log10 of the bound (solid) and of ΔJ (dashed) against β for each σ²."""
    plt = pyplot()

    names = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(11, 4), dpi=110)
    for ax, name in zip(axes, names):
        sub = [r for r in rows if r["case"] == name]
        for s in sorted({r["sigma2"] for r in sub}):
            pts = [r for r in sub if r["sigma2"] == s]
            bs = [r["beta"] for r in pts]
            (line,) = ax.semilogx(bs, [r["log10_bound"] for r in pts], label=f"bound, σ²={s:g}")
            ax.semilogx(bs, [math.log10(max(r["delta_j"], 1e-300)) for r in pts], ls="--", color=line.get_color())
            vac = [r for r in pts if r["vacuous"]]
            ax.semilogx([r["beta"] for r in vac], [r["log10_bound"] for r in vac], "x", color=line.get_color())
        ax.set_yscale("symlog", linthresh=10.0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("β")
        ax.set_ylabel("log10 (solid: bound, dashed: true ΔJ; ×: γ ≥ 1)")
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4096, help="Monte-Carlo offline closed loops")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/tightness"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = study(args.trials, args.seed)
    print(format_rows(rows))
    atomic_write_csv(args.out / "tightness.csv", rows)
    print(f"wrote {args.out / 'tightness.csv'} and {tightness_figure(rows, args.out / 'tightness.png')}")


if __name__ == "__main__":
    main()

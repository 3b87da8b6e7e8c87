"""How well SV-MPC's particles approximate the exact Gibbs measure, against particles, iterations,
learning rate and a decaying schedule, on the linearised paper quadrotor at the paper's β values.

``python scripts/svgd_accuracy.py [--quick] [--out DIR]``: for every setting, the particles at one
(x̂, t) (:func:`torchbr.experiments.svmpc_variants.linearised_scene`) against the Gibbs measure
p_t(U)·exp(−βC_t(x̂, U)) (:func:`torchbr.gibbs_sequence`, exact for this LQ problem): the largest
mean error in Gibbs standard deviations, the range of the per-coordinate standard-deviation ratios,
the whitened spread (1: as spread as the Gibbs measure) and the kernel Stein discrepancy.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import torch

from torchbr.experiments.svmpc_variants import linearised_scene
from torchbr.files import atomic_write_csv, atomic_write_text
from torchbr.inference import gibbs_discrepancy, kernel_stein_discrepancy
from torchbr.plots import pyplot, save_figure
from torchbr.policies.gibbs_sequence import gibbs_sequence
from torchbr.policies.svmpc import SVMPC

BETAS = (1e3, 1e4, 1e5)
GRID = {"particles": (16, 64), "iterations": (500, 2000), "lr": (0.1, 0.01), "lr_decay": (1.0, 0.01)}


def study(grid: dict = GRID, betas=BETAS, t: int = 6, clip: float = 1.0, seed: int = 0) -> list[dict]:
    """One row per (setting, β): the discrepancies of the particles from the exact Gibbs measure."""
    problem, prior, x = linearised_scene(t)
    beta = torch.tensor(betas, dtype=torch.float64)
    target = gibbs_sequence(problem, prior, beta, x, t)
    rows = []
    for particles, iterations, lr, lr_decay in itertools.product(*grid.values()):
        svmpc = SVMPC(
            problem, prior, beta, num_particles=particles, iterations=iterations, lr=lr, clip=clip, lr_decay=lr_decay
        )
        svmpc(x, t, generator=torch.Generator().manual_seed(seed))
        U = svmpc.particles.flatten(-2)  # (B, P, D)
        fit = gibbs_discrepancy(U, target)
        _, grad_c = problem.cost_and_grad(x, svmpc.particles)
        score = (svmpc.prior.grad_log_prob(svmpc.particles, t) - beta[:, None, None, None] * grad_c).flatten(-2)
        ksd = kernel_stein_discrepancy(U, score)
        sd_ratio = fit.variance_ratio.sqrt()
        for i, b in enumerate(betas):
            rows.append(
                {
                    "particles": particles,
                    "iterations": iterations,
                    "lr": lr,
                    "lr_decay": lr_decay,
                    "beta": b,
                    "mean_error_max": float(fit.mean_error[i].max()),
                    "sd_ratio_min": float(sd_ratio[i].min()),
                    "sd_ratio_max": float(sd_ratio[i].max()),
                    "whitened_spread": float(fit.whitened_spread[i]),
                    "ksd": float(ksd[i]),
                    "within_20pct": bool(((sd_ratio[i] - 1).abs() <= 0.2).all()),
                }
            )
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = [
        f"{'P':>3} {'iters':>5} {'lr':>5} {'decay':>6} {'beta':>7} {'mean err':>9} {'sd ratio':>15} "
        f"{'spread':>7} {'KSD':>10} {'within 20%':>10}"
    ]
    for r in rows:
        lines.append(
            f"{r['particles']:3d} {r['iterations']:5d} {r['lr']:5g} {r['lr_decay']:6g} {r['beta']:7.0e} "
            f"{r['mean_error_max']:9.3g} {r['sd_ratio_min']:6.3g} – {r['sd_ratio_max']:<6.3g} "
            f"{r['whitened_spread']:7.3g} {r['ksd']:10.3g} {str(r['within_20pct']):>10}"
        )
    return "\n".join(lines)


def figure(rows: list[dict], path: Path) -> Path:
    """The whitened spread of each setting (x: setting, one line per β); 1 is the Gibbs spread."""
    plt = pyplot()
    settings = list(dict.fromkeys((r["particles"], r["iterations"], r["lr"], r["lr_decay"]) for r in rows))
    fig, ax = plt.subplots(figsize=(9, 4), dpi=110)
    for b in sorted({r["beta"] for r in rows}):
        ys = [
            next(
                r["whitened_spread"]
                for r in rows
                if r["beta"] == b and (r["particles"], r["iterations"], r["lr"], r["lr_decay"]) == s
            )
            for s in settings
        ]
        ax.semilogy(range(len(settings)), ys, marker="o", label=f"β = {b:g}")
    ax.axhspan(0.8, 1.2, color="tab:green", alpha=0.15, label="within 20% of the Gibbs spread")
    ax.set_xticks(range(len(settings)), [f"P{p} it{i}\nlr{lr:g} d{d:g}" for p, i, lr, d in settings], fontsize=6)
    ax.set_ylabel("whitened spread of the particles")
    ax.set_title("SV-MPC particles against the exact Gibbs measure (linearised quadrotor)", fontsize=10)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two small settings, for a first look and the tests")
    parser.add_argument("--out", type=Path, default=Path("outputs/svgd_accuracy"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    grid = {"particles": (8,), "iterations": (50,), "lr": (0.1,), "lr_decay": (1.0, 0.01)} if args.quick else GRID
    rows = study(grid)
    text = format_rows(rows)
    print(text)
    atomic_write_csv(args.out / "svgd_accuracy.csv", rows)
    atomic_write_text(args.out / "svgd_accuracy.txt", text + "\n")
    print(
        f"wrote {args.out / 'svgd_accuracy.csv'}, svgd_accuracy.txt and {figure(rows, args.out / 'svgd_accuracy.png')}"
    )


if __name__ == "__main__":
    main()

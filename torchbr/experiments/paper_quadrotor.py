"""The paper's nonlinear experiment: SV-MPC on the planar quadrotor over β and noise level s.

``torchbr experiment=paper_quadrotor`` (or ``python scripts/paper_quadrotor.py``) runs it: the
paper's SV-MPC (16 particles, 2000 Adam steps at lr 0.1, ∞-clip 1, median bandwidth), noise std
s·v for s ∈ {0, 1, 2, 3} (σ² = s² with ``error.scale`` = v²), β ∈ {0} ∪ 10^[3, 6] ∪ {∞}, 100
trials. ``error=shared`` gives every trial one noise sequence, as the paper's code did;
``controller=mpc`` runs the gradient-MPC baseline; ``controller.variant=paper`` the paper code's
SV-MPC. This module reads such jobs into a table of SV-MPC's rows and the baseline's
(:func:`cost_table`) and draws tables side by side (:func:`svmpc_cost_figure`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from torchbr.plots import pyplot, save_figure

#: The runner's error option for each noise mode.
NOISE_MODES = {"independent": "gaussian", "shared": "shared"}


@dataclass
class CostTable:
    """Mean total cost ± s.e. per (row, s): the β rows of SV-MPC, then the gradient-MPC baseline.

    ``beta`` (R,) with ∞ for the baseline's row, ``noise_levels`` s (S,), ``mean`` and ``se``
    (R, S), ``beta_star`` per s (the argmin over the SV-MPC rows), ``trials``, ``variant``, ``noise``.
    """

    beta: list[float]
    noise_levels: list[float]
    mean: torch.Tensor
    se: torch.Tensor
    beta_star: list[float]
    trials: int
    variant: str
    noise: str


def cost_table(svmpc, baseline, *, variant: str, noise: str) -> CostTable:
    """The table of a paper_quadrotor job of SV-MPC and one of ``controller=mpc`` on the same grid
    (:class:`torchbr.runner.Result` each)."""
    rows = svmpc.rows + [r for r in baseline.rows if math.isinf(r["beta"])]
    beta = list(dict.fromkeys(r["beta"] for r in svmpc.rows)) + [math.inf]
    sigma2 = list(dict.fromkeys(r["sigma2"] for r in rows))
    count = len(beta) - 1

    def cell(key: str) -> torch.Tensor:
        return torch.tensor([r[key] for r in rows], dtype=torch.float64).reshape(len(beta), len(sigma2))

    mean = cell("cost_online")
    return CostTable(
        beta=beta,
        noise_levels=[math.sqrt(s) for s in sigma2],
        mean=mean,
        se=cell("cost_online_se"),
        beta_star=[beta[int(i)] for i in mean[:count].argmin(0)],
        trials=int(rows[0]["n_trials"]),
        variant=variant,
        noise=noise,
    )


def svmpc_cost_figure(tables: dict[str, CostTable], path: Path, ncols: int | None = None) -> Path:
    """Mean total cost ± s.e. against β per noise level s, one panel per table (for instance
    independent against shared noise); the gradient-MPC baseline as dashed lines; β = 0 and ∞
    drawn as the ends. ``ncols`` panels per row (default all in one row)."""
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

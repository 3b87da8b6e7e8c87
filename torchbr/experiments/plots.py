"""Figures of the experiments (matplotlib, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from torchbr.analytic import BetaStar


def plot_cost_vs_beta(beta: torch.Tensor, sigma2: torch.Tensor, cost: torch.Tensor, lqr: torch.Tensor,
                      star: BetaStar, path: Path, shade: tuple[float, float] | None = None,
                      title: str = "Exact online cost of LQBR against β") -> Path:
    """Online cost (B, S) over finite β (B,) per σ² (S,), LQR as dashed lines, β* as stars."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    for j, s in enumerate(sigma2.tolist()):
        line, = ax.loglog(beta.cpu(), cost[:, j].cpu(), label=f"σ² = {s:g}")
        ax.axhline(float(lqr[j]), color=line.get_color(), ls="--", lw=0.8)
        b = float(star.beta[j])
        if math.isfinite(b) and b > 0:
            ax.plot([b], [float(star.cost[j])], marker="*", ms=14, color=line.get_color(), mec="k")
    if shade is not None:
        ax.axvspan(*shade, color="0.9", zorder=0, label="paper's β grid")
    ax.set_xlabel("β (inverse temperature)")
    ax.set_ylabel("expected online cost")
    ax.set_title(title + "\n(dashed: LQR, β = ∞; ★: β* by golden section)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path

"""Bounded rationality on a Kalman estimate: the paper's linearised quadrotor measured in
position and angle only, exact online costs of LQBR on the filter's estimate against β, beside
LQR (the LQG controller) and beside the paper's additive-noise model.

Measurement y = (y, z, θ) + v, v ~ N(0, σ² diag(v_y, v_z, v_θ)) with the paper's error scale v on
those coordinates; the velocities are not measured. The filter's prior is x₀'s distribution and
the plant has no process noise (the paper's). Two additive models beside it: the paper's
x̂ = x + N(0, σ² diag(v)) on all six coordinates, and one matched to the filter, whose error
covariance is the time average of the filter's P_{t|t} diagonal.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch

from torchbr.analytic import error_cost_weight, expected_cost
from torchbr.beta_star import grid_beta_star
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import QuadrotorSetup, paper_linear
from torchbr.filters import KalmanFilter
from torchbr.policies import LQBR

#: The measured coordinates of the state (y, z, θ, y', z', θ'): positions and the angle.
MEASURED = (0, 1, 2)


def measurement_filter(setup: QuadrotorSetup, sigma2: torch.Tensor) -> KalmanFilter:
    """The Kalman filter of (y, z, θ) measured with noise σ² diag(v) (a grid over σ², which must be > 0)."""
    problem, dtype = setup.problem, setup.problem.dynamics.A.dtype
    C = torch.eye(problem.state_dim, dtype=dtype)[list(MEASURED)]
    V = sigma2[:, None, None] * torch.diag(setup.error_scale[list(MEASURED)])
    return KalmanFilter(problem.dynamics, C, V, x0=setup.x0)


@dataclass
class KalmanStudy:
    """Exact online costs (β, σ²) on the filter's estimate (``filtered``), with the paper's additive
    error (``additive``) and with the additive error matched to the filter (``matched``); β* of
    each (σ²,); the filter's time-averaged error variances (σ², n)."""

    beta: torch.Tensor
    sigma2: torch.Tensor
    filtered: torch.Tensor
    additive: torch.Tensor
    matched: torch.Tensor
    beta_star: dict
    error_variance: torch.Tensor

    def as_dict(self) -> dict:
        finite = lambda t: [[None if not math.isfinite(v) else v for v in row] for row in t.tolist()]  # noqa: E731
        return {
            "beta": [None if math.isinf(b) else b for b in self.beta.tolist()],
            "beta_inf_is_lqr": True,
            "sigma2": self.sigma2.tolist(),
            "cost_filtered": finite(self.filtered),
            "cost_additive": finite(self.additive),
            "cost_matched": finite(self.matched),
            "beta_star": {k: [float(b) for b in v] for k, v in self.beta_star.items()},
            "filter_error_variance": self.error_variance.tolist(),
        }


def run(setup: QuadrotorSetup | None = None, sigma2=(1e-2, 1.0, 4.0, 9.0), betas: int = 241) -> KalmanStudy:
    """Every cost in one batched call per model; β = 10^linspace(0, 6, betas) and ∞ (LQR); β* the
    grid's argmin (so all three models are searched alike)."""
    setup = setup or paper_linear()
    problem, prior, x0 = setup.problem, setup.prior, setup.x0
    dtype = problem.dynamics.A.dtype
    sigma2 = torch.as_tensor(sigma2, dtype=dtype)
    beta = torch.cat((10.0 ** torch.linspace(0.0, 6.0, betas, dtype=dtype), torch.tensor([math.inf], dtype=dtype)))
    kf = measurement_filter(setup, sigma2)
    policy = LQBR(problem, prior, beta[:, None])
    variance = kf.gains(problem.horizon)[1].diagonal(dim1=-2, dim2=-1).mean(0)  # (σ², n)
    offline = expected_cost(problem, policy, x0)
    G = error_cost_weight(problem, policy)  # J_on = J_off + tr(G Σ_e) for any additive Σ_e
    costs = {
        "filtered": expected_cost(problem, policy, x0, kf),
        "additive": expected_cost(problem, policy, x0, GaussianError(sigma2, setup.error_scale)),
        "matched": offline + (G * torch.diag_embed(variance)).sum((-1, -2)),
    }
    stars = {name: grid_beta_star(beta, c).beta for name, c in costs.items()}
    return KalmanStudy(beta, sigma2, costs["filtered"], costs["additive"], costs["matched"], stars, variance)


def write(study: KalmanStudy, folder: Path) -> dict[str, Path]:
    """study.json, study.md (β* and the costs at β*, LQR and the best β per model) and the figure."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.json").write_text(json.dumps(study.as_dict(), indent=1) + "\n")
    (folder / "study.md").write_text(format_table(study) + "\n")
    return {"json": folder / "study.json", "table": folder / "study.md", "figure": plot(study, folder / "study.png")}


def format_table(study: KalmanStudy) -> str:
    """A Markdown table: per σ² and model, LQR's cost, the best cost over β and β*."""
    rows = ["| σ² | model | LQR cost | best cost | β* | gain over LQR |", "|---|---|---|---|---|---|"]
    for j, s2 in enumerate(study.sigma2.tolist()):
        for name in ("filtered", "additive", "matched"):
            costs = getattr(study, name)[:, j]
            lqr, best = float(costs[-1]), float(costs.min())
            star = float(study.beta_star[name][j])
            rows.append(f"| {s2:g} | {name} | {lqr:.4g} | {best:.4g} | {star:.3g} | {100 * (lqr - best) / lqr:.2f}% |")
    return "\n".join(rows)


def plot(study: KalmanStudy, path: Path) -> Path:
    """Online cost against β per σ², one panel each, the three models; LQR as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(study.sigma2)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.2), squeeze=False)
    finite = study.beta[:-1]
    for j, ax in enumerate(axes[0]):
        for name, colour in (("filtered", "C0"), ("additive", "C1"), ("matched", "C2")):
            costs = getattr(study, name)[:, j]
            ax.loglog(finite, costs[:-1], color=colour, label=f"LQBR, {name}")
            ax.axhline(float(costs[-1]), color=colour, ls="--", lw=0.8)
        ax.set_title(f"σ² = {float(study.sigma2[j]):g}")
        ax.set_xlabel("β")
    axes[0][0].set_ylabel("exact online cost (dashed: LQR)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> KalmanStudy:
    """``python scripts/kalman_study.py [--out docs/kalman] [--sigma2 0.01 1 4 9]``."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/kalman", help="folder for study.json, study.md, study.png")
    parser.add_argument("--sigma2", type=float, nargs="+", default=[1e-2, 1.0, 4.0, 9.0])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    study = run(sigma2=args.sigma2)
    paths = write(study, Path(args.out))
    print(format_table(study))
    print("wrote", ", ".join(str(p) for p in paths.values()))
    return study

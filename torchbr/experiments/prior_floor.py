"""What decides the paper's linear result: the prior's variance floor against β* and the online cost.

``python scripts/prior_floor.py [--out DIR]``: for each absolute floor ε (10⁻¹⁶ … 10⁻⁸, and the
minimal prior) added to the LQR input covariances K_t C_t K_tᵀ, the exact online cost of LQBR over
a wide β range (β = 0 and ∞ included), the continuous β* per σ², and the β at which each input's
gain reaches half of LQR's. The moment input's LQR variance is 1e-16…1e-11, so ε decides how
much it may follow the estimate at a given β.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import torch

from torchbr.analytic import expected_cost
from torchbr.beta_star import exact_beta_star
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import paper_linear
from torchbr.files import atomic_write_csv, atomic_write_text
from torchbr.plots import pyplot, save_figure
from torchbr.policies.lq import LQBR, LQR

#: The floors of the study; None is the minimal prior (only the jitter the Cholesky factorisation needs).
FLOORS = (None,) + tuple(10.0**k for k in range(-16, -7))


@dataclass
class FloorStudy:
    """Per floor (F,) and σ² (S,): ``beta_star``, ``cost_star``, ``cost_zero`` (β → 0, the prior),
    ``cost_lqr`` (S,); ``curves`` (F, B, S) the online cost over ``beta`` (B,); ``half_gain`` (F, m)
    the β at which input i's gain over all steps, ‖K_i‖_F/‖K_i^LQR‖_F, reaches one half;
    ``moment_variance`` (F, T) the prior's moment-input variances."""

    floors: tuple
    sigma2: torch.Tensor
    beta: torch.Tensor
    curves: torch.Tensor
    beta_star: torch.Tensor
    cost_star: torch.Tensor
    cost_zero: torch.Tensor
    cost_lqr: torch.Tensor
    half_gain: torch.Tensor
    moment_variance: torch.Tensor

    def rows(self) -> list[dict]:
        """One row per (floor, σ²): β*, the costs at β*, β → 0 and LQR, the gain over LQR, half-gain βs."""
        out = []
        for f, floor in enumerate(self.floors):
            for j, s in enumerate(self.sigma2.tolist()):
                star, lqr = float(self.cost_star[f, j]), float(self.cost_lqr[j])
                out.append(
                    {
                        "floor": "minimal" if floor is None else f"{floor:g}",
                        "sigma2": s,
                        "beta_star": float(self.beta_star[f, j]),
                        "cost_beta_star": star,
                        "cost_beta_zero": float(self.cost_zero[f, j]),
                        "cost_lqr": lqr,
                        "gain_over_lqr": 1 - star / lqr,
                        "half_gain_beta_thrust": float(self.half_gain[f, 0]),
                        "half_gain_beta_moment": float(self.half_gain[f, 1]),
                    }
                )
        return out


def run(sigma2=(1.0, 4.0, 9.0), floors=FLOORS, beta: torch.Tensor | None = None) -> FloorStudy:
    """The exact study: every β and σ² of a floor in one batched call, a floor per set-up."""
    base = paper_linear(floor=None)
    problem, x0 = base.problem, base.x0
    dtype = problem.dynamics.A.dtype
    beta = 10.0 ** torch.linspace(-6.0, 12.0, 181, dtype=dtype) if beta is None else beta.to(dtype)
    sigma2 = torch.as_tensor(sigma2, dtype=dtype)
    error = GaussianError(sigma2, base.error_scale)
    lqr = LQR(problem)
    lqr_gain = lqr.K.norm(dim=-1).norm(dim=0)  # (m,) over all steps
    curves, stars, costs, zeros, halves, variances = [], [], [], [], [], []
    for floor in floors:
        prior = paper_linear(floor=floor).prior
        curves.append(expected_cost(problem, LQBR(problem, prior, beta[:, None]), x0, error))
        star = exact_beta_star(problem, prior, x0, error)
        stars.append(star.beta)
        costs.append(star.cost)
        zeros.append(expected_cost(problem, LQBR(problem, prior, 0.0), x0, error))
        gain = LQBR(problem, prior, beta).K.norm(dim=-1).norm(dim=-2) / lqr_gain  # (B, m)
        halves.append(_first_crossing(beta, gain, 0.5))
        variances.append(prior.covariance_matrix[:, 1, 1])
    return FloorStudy(
        tuple(floors),
        sigma2,
        beta,
        torch.stack(curves),
        torch.stack(stars),
        torch.stack(costs),
        torch.stack(zeros),
        expected_cost(problem, lqr, x0, error),
        torch.stack(halves),
        torch.stack(variances),
    )


def _first_crossing(beta: torch.Tensor, ratio: torch.Tensor, level: float) -> torch.Tensor:
    """The β (interpolated in log β) where each column of ratio (B, m) first reaches ``level``; inf if never."""
    above = ratio >= level
    i = torch.where(above.any(0), above.to(torch.int64).argmax(0), torch.full_like(above[0], -1, dtype=torch.int64))
    lo = (i - 1).clamp_min(0)
    idx = torch.arange(ratio.shape[1])
    r0, r1 = ratio[lo, idx], ratio[i.clamp_min(0), idx]
    l0, l1 = beta[lo].log10(), beta[i.clamp_min(0)].log10()
    frac = ((level - r0) / (r1 - r0).clamp_min(1e-300)).clamp(0, 1)
    out = 10.0 ** (l0 + frac * (l1 - l0))
    return torch.where(i > 0, out, torch.where(i == 0, beta[0].expand_as(out), torch.full_like(out, math.inf)))


def format_study(study: FloorStudy) -> str:
    """The table as text, one line per (floor, σ²), and the gain analysis per floor."""
    lines = [
        f"{'floor':>8} {'sigma2':>6} {'beta*':>11} {'J(beta*)':>10} {'J(beta->0)':>11} {'J(LQR)':>9} {'below LQR':>9}"
    ]
    for r in study.rows():
        lines.append(
            f"{r['floor']:>8} {r['sigma2']:6g} {r['beta_star']:11.4g} {r['cost_beta_star']:10.5g} "
            f"{r['cost_beta_zero']:11.5g} {r['cost_lqr']:9.5g} {100 * r['gain_over_lqr']:8.1f}%"
        )
    lines += [
        "",
        "gains over all steps, ‖K_i‖_F/‖K_i^LQR‖_F for input i: the β where each reaches one half, "
        "beside β* at the first σ²",
        f"{'floor':>8} {'thrust':>10} {'moment':>10} {'beta*':>10} {'beta*/moment':>13} {'moment·floor':>13}",
    ]
    for f, floor in enumerate(study.floors):
        half, star = study.half_gain[f], float(study.beta_star[f, 0])
        scaled = "" if floor is None else f"{float(half[1]) * floor:.3g}"
        lines.append(
            f"{'minimal' if floor is None else f'{floor:g}':>8} {half[0]:10.3g} {half[1]:10.3g} {star:10.4g} "
            f"{star / float(half[1]):13.3g} {scaled:>13}"
        )
    return "\n".join(lines)


def prior_floor_figure(study, path: Path) -> Path:
    """Exact online cost against β per σ² (panels) for each prior floor (lines), LQR dashed, β* starred."""
    plt = pyplot()
    S = len(study.sigma2)
    fig, axes = plt.subplots(1, S, figsize=(4.2 * S, 4.0), dpi=110, sharex=True)
    cmap = plt.get_cmap("viridis")
    F = len(study.floors)
    for j, ax in enumerate(axes):
        for f, floor in enumerate(study.floors):
            color = "k" if floor is None else cmap((f - 1) / max(F - 2, 1))
            label = "minimal prior" if floor is None else f"floor 1e{round(math.log10(floor))}"
            ax.loglog(
                study.beta,
                study.curves[f, :, j],
                color=color,
                lw=1.6 if floor is None else 1.0,
                ls=":" if floor is None else "-",
                label=label,
            )
            b = float(study.beta_star[f, j])
            if math.isfinite(b) and b > 0:
                ax.plot([b], [float(study.cost_star[f, j])], "*", ms=10, color=color, mec="k", mew=0.5)
        ax.axhline(float(study.cost_lqr[j]), color="r", ls="--", lw=1, label="LQR (β = ∞)")
        ax.axvspan(10.0, 10**2.7, color="0.92", zorder=0)
        ax.set_title(f"σ² = {float(study.sigma2[j]):g}", fontsize=10)
        ax.set_xlabel("β")
    axes[0].set_ylabel("exact online cost")
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle("The prior's variance floor decides where β* lies (grey: the paper's β grid; ★ β*)", fontsize=10)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("outputs/prior_floor"),
        help="write floor_study.csv, floor_study.txt and floor_study.png here",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    study = run()
    text = format_study(study)
    print(text)
    atomic_write_csv(args.out / "floor_study.csv", study.rows())
    atomic_write_text(args.out / "floor_study.txt", text + "\n")
    figure = prior_floor_figure(study, args.out / "floor_study.png")
    print(f"wrote {args.out / 'floor_study.csv'}, floor_study.txt and {figure}")


if __name__ == "__main__":
    main()

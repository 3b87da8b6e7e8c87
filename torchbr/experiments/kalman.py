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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch

from torchbr.analytic import error_cost_weight, expected_cost
from torchbr.beta_star import grid_beta_star
from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import paper_linear, paper_quadrotor
from torchbr.filters import ExtendedKalmanFilter, KalmanFilter
from torchbr.policies import LQBR, SVMPC, ImportanceSampling
from torchbr.setup import Setup

#: The measured coordinates of the state (y, z, θ, y', z', θ'): positions and the angle.
MEASURED = (0, 1, 2)


def measurement_filter(
    setup: Setup,
    sigma2: torch.Tensor,
    measured: Sequence[int] = MEASURED,
    W=None,
    extended: bool = False,
    scale=None,
) -> KalmanFilter | ExtendedKalmanFilter:
    """The Kalman filter (``extended``: the EKF, for a nonlinear plant) of the set-up's problem that
    measures the coordinates ``measured`` with noise σ² diag(v) on them: a grid over σ² (> 0).

    Args:
        setup: the set-up; its x₀ is the filter's prior, its process noise (if any) its model's.
        sigma2: σ², a float or a 1-D grid (S,) of positive values.
        measured: the measured state coordinates, distinct.
        W: the process noise of the filter's model (n, n); None: the set-up's.
        extended: the extended Kalman filter (Jacobians by autograd) instead of the Kalman filter,
            which needs linear dynamics.
        scale: v (n,); None: the set-up's error scale.

    Returns:
        The filter, batch shape (S,) (or () for a float σ²).

    Raises:
        ValueError: a σ² that is not positive, bad coordinates, or a linear filter of a nonlinear plant.
    """
    problem, n = setup.problem, setup.problem.state_dim
    measured = list(measured)
    if not measured or any(not 0 <= i < n for i in measured) or len(set(measured)) != len(measured):
        raise ValueError(f"measured: expected distinct state coordinates in 0..{n - 1}, got {measured}")
    if not extended and not problem.is_linear_quadratic:
        raise ValueError(
            "extended: the Kalman filter needs linear dynamics (a linearised set-up); extended=true (error=ekf) "
            "filters a nonlinear one"
        )
    sigma2 = torch.as_tensor(sigma2, dtype=setup.x0.mean.dtype, device=setup.x0.mean.device)
    if bool((sigma2 <= 0).any()):
        raise ValueError(f"sigma2: a filter needs positive measurement noise, got {sigma2.tolist()} (drop the 0)")
    scale = setup.error_scale if scale is None else torch.as_tensor(scale).to(setup.error_scale)
    if not bool((scale[measured] > 0).all()):
        raise ValueError(
            f"scale: a filter needs positive variances on the measured {measured}, got {scale[measured].tolist()}"
        )
    W = setup.process_noise if W is None else W
    V = sigma2[..., None, None] * torch.diag(scale[measured])
    if extended:
        return ExtendedKalmanFilter(problem.dynamics, lambda x: x[..., measured], V, W, x0=setup.x0)
    C = torch.eye(problem.state_dim, dtype=V.dtype, device=V.device)[measured]
    return KalmanFilter(problem.dynamics, C, V, W, x0=setup.x0)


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


def run(setup: Setup | None = None, sigma2=(1e-2, 1.0, 4.0, 9.0), betas: int = 241) -> KalmanStudy:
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
    additive = GaussianError(sigma2, setup.error_scale).cov
    costs = {
        "filtered": expected_cost(problem, policy, x0, kf),
        "additive": offline + (G * additive).sum((-1, -2)),
        "matched": offline + (G * torch.diag_embed(variance)).sum((-1, -2)),
    }
    stars = {name: grid_beta_star(beta, c).beta for name, c in costs.items()}
    return KalmanStudy(beta, sigma2, costs["filtered"], costs["additive"], costs["matched"], stars, variance)


def nonlinear(
    trials: int = 100,
    sigma2=(1.0, 4.0),
    betas=(1e3, 1e5, math.inf),
    samples: int = 512,
    particles: int = 16,
    iterations: int = 200,
    seed: int = 0,
) -> dict:
    """Monte Carlo on the nonlinear quadrotor: importance sampling and SV-MPC on an extended
    Kalman filter's estimate of (y, z, θ) measured with noise σ² diag(v) there, against the same
    controllers on the paper's additive noise N(0, σ² diag(v)) on all six coordinates. Returns
    {controller: {model: {"mean", "se"}: (β, σ²) lists}} and the settings; the same x₀ draws and
    generator seed for every run."""
    setup = paper_quadrotor()
    problem, dtype = setup.problem, setup.problem.cost.Q.dtype
    scale = setup.error_scale.to(dtype) ** 2  # the nonlinear experiment's noise: std s·v, variance s²·v²
    s2 = torch.as_tensor(sigma2, dtype=dtype)
    models = {
        "ekf": measurement_filter(setup, s2, extended=True, scale=scale),
        "additive": GaussianError(s2, scale),
    }
    b = torch.tensor(betas, dtype=dtype)[:, None]
    controllers = {
        "importance_sampling": ImportanceSampling(problem, setup.prior, b, num_samples=samples),
        "svmpc": SVMPC(
            problem, setup.prior, b, num_particles=particles, iterations=iterations, lr=0.1, clip=1.0, backend="auto"
        ),
    }
    x0 = sample_mvn(setup.x0, trials, torch.Generator().manual_seed(seed))
    out = {}
    for cname, policy in controllers.items():
        out[cname] = {}
        for mname, model in models.items():
            cost = simulate(problem, policy, x0, model, torch.Generator().manual_seed(seed + 1)).total_cost
            out[cname][mname] = {"mean": cost.mean(-1).tolist(), "se": (cost.std(-1) / math.sqrt(trials)).tolist()}
    named = [b if math.isfinite(b) else "inf" for b in betas]  # JSON has no infinity
    sizes = dict(samples=samples, particles=particles, iterations=iterations)
    settings = dict(trials=trials, sigma2=list(sigma2), betas=named, **sizes, seed=seed)
    return {"settings": settings, "results": out}


def format_nonlinear(result: dict) -> str:
    """A Markdown table of :func:`nonlinear`'s mean costs ± s.e."""
    st = result["settings"]
    rows = ["| controller | β | σ² | on the EKF | on additive noise |", "|---|---|---|---|---|"]
    for cname, models in result["results"].items():
        for i, beta in enumerate(st["betas"]):
            for j, s2 in enumerate(st["sigma2"]):
                cells = [f"{models[m]['mean'][i][j]:.4g} ± {models[m]['se'][i][j]:.2g}" for m in ("ekf", "additive")]
                rows.append(f"| {cname} | {float(beta):g} | {s2:g} | {cells[0]} | {cells[1]} |")
    return "\n".join(rows)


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
    parser.add_argument("--nonlinear-trials", type=int, default=100, help="0 skips the nonlinear Monte Carlo")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    study = run(sigma2=args.sigma2)
    paths = write(study, Path(args.out))
    print(format_table(study))
    if args.nonlinear_trials:
        start = time.perf_counter()
        result = nonlinear(trials=args.nonlinear_trials)
        result["seconds"] = time.perf_counter() - start
        (Path(args.out) / "nonlinear.json").write_text(json.dumps(result, indent=1) + "\n")
        (Path(args.out) / "nonlinear.md").write_text(format_nonlinear(result) + "\n")
        print(format_nonlinear(result))
    print("wrote", ", ".join(str(p) for p in paths.values()))
    return study

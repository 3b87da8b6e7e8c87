"""The double-slit experiment: the routes' weights exp(−β·path length) over the prior's successes,
the closed loop of receding-horizon importance sampling under position-estimation error, the
figure, and the runner's task (``torchbr experiment=double_slit``), which is the experiment."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.experiments.double_slit.rollouts import Rollouts, prior_rollouts
from torchbr.experiments.double_slit.scene import (
    DOUBLE_SLIT_GOAL,
    DOUBLE_SLIT_OBSTACLES,
    DOUBLE_SLIT_START,
    NARROW_SLIT,
    WIDE_SLIT,
    DoubleSlit,
    crossing_height,
    double_slit,
    goal_drift_proposal,
    through,
)
from torchbr.files import atomic_write_csv
from torchbr.inference import effective_sample_size, log_weights
from torchbr.plots import pyplot, save_figure
from torchbr.systems.workspace import CRASHED, GOAL, GOAL_RULES, MOVING


@dataclass
class RouteTable:
    """Per β (B,): ``p_wide`` and its Monte-Carlo s.e., ``cost_mean``, ``ess``."""

    beta: torch.Tensor
    p_wide: torch.Tensor
    p_wide_se: torch.Tensor
    cost_mean: torch.Tensor
    ess: torch.Tensor


def route_statistics(rollouts: Rollouts, beta: torch.Tensor) -> RouteTable:
    """Self-normalised weights exp(−β·cost) over the successes, for every β (B,) at once."""
    beta = beta.to(rollouts.cost)
    lw = log_weights(rollouts.cost.expand(beta.shape + rollouts.cost.shape), beta, dim=-1)
    w = lw.exp()
    p = (w * rollouts.wide.to(w)).sum(-1)
    ess = effective_sample_size(lw)
    return RouteTable(beta, p, (p * (1 - p) / ess).sqrt(), (w * rollouts.cost).sum(-1), ess)


def route_rows(rollouts: Rollouts, table: RouteTable) -> list[dict]:
    """metrics.csv rows: beta, p_wide_slit, p_wide_slit_se, cost_mean, ess, n_success, n_rollouts."""
    return [
        {
            "beta": b,
            "p_wide_slit": float(table.p_wide[i]),
            "p_wide_slit_se": float(table.p_wide_se[i]),
            "cost_mean": float(table.cost_mean[i]),
            "ess": float(table.ess[i]),
            "n_success": len(rollouts.cost),
            "n_rollouts": rollouts.n_rollouts,
        }
        for i, b in enumerate(table.beta.tolist())
    ]


@dataclass
class ClosedLoopTable:
    """Per (β, σ²): success, collision (crash) and timeout rates, mean path length of the
    successes, and the fractions of trials through the wide and the narrow slit."""

    beta: torch.Tensor
    sigma2: torch.Tensor
    success: torch.Tensor
    crash: torch.Tensor
    timeout: torch.Tensor
    length: torch.Tensor
    wide: torch.Tensor
    narrow: torch.Tensor
    trials: int
    seconds: float

    def rows(self) -> list[dict]:
        """One row per (β, σ²): the rates, the path length and the route fractions."""
        keys = ("success", "crash", "timeout", "length", "wide", "narrow")
        return [
            {"beta": b, "sigma2": s, **{k: float(getattr(self, k)[i, j]) for k in keys}, "n_trials": self.trials}
            for i, b in enumerate(self.beta.tolist())
            for j, s in enumerate(self.sigma2.tolist())
        ]


def closed_loop_study(
    setup: DoubleSlit,
    beta: torch.Tensor,
    sigma2: torch.Tensor,
    *,
    trials: int,
    num_samples: int,
    seed: int = 0,
    proposal: MultivariateNormal | None = None,
) -> ClosedLoopTable:
    """Receding-horizon importance sampling (mode "sample") with position-estimation error
    x̂ = x + N(0, σ² I) on (p_x, p_y); the whole (β, σ², trial) grid in one simulation.

    Args:
        setup: the double slit.
        beta: (B,) inverse temperatures; sigma2: (S,) error variances.
        trials: closed loops per (β, σ²); num_samples: importance samples per step.
        seed: of the closed loops' generator.
        proposal: the sampler's proposal; None: :func:`goal_drift_proposal`.
    """
    from torchbr.closed_loop import simulate
    from torchbr.estimation import GaussianError
    from torchbr.policies.importance_sampling import ImportanceSampling

    dtype = setup.start.dtype
    beta, sigma2 = beta.to(dtype), sigma2.to(dtype)
    error = GaussianError(sigma2, torch.tensor([1.0, 1.0, 0.0], dtype=dtype))
    proposal = goal_drift_proposal(setup) if proposal is None else proposal
    policy = ImportanceSampling(setup.problem, setup.prior, beta[:, None], num_samples=num_samples, proposal=proposal)
    start = time.perf_counter()
    x0 = setup.start.expand(trials, 3).clone()
    sim = simulate(setup.problem, policy, x0, error, torch.Generator().manual_seed(seed))
    seconds = time.perf_counter() - start
    status, y = sim.states[..., -1, 2], crossing_height(sim.states[..., :2])
    ok = status == GOAL
    length = torch.where(ok, sim.total_cost, torch.full_like(sim.total_cost, math.nan)).nanmean(-1)
    rate = lambda m: m.to(dtype).mean(-1)  # noqa: E731
    return ClosedLoopTable(
        beta=beta,
        sigma2=sigma2,
        success=rate(ok),
        crash=rate(status == CRASHED),
        timeout=rate(status == MOVING),
        length=length,
        wide=rate(through(y, WIDE_SLIT)),
        narrow=rate(through(y, NARROW_SLIT)),
        trials=trials,
        seconds=seconds,
    )


def format_closed_loop(table: ClosedLoopTable) -> str:
    """The closed-loop table as text, one line per (β, σ²)."""
    head = ("beta", "sigma2", "success", "crash", "timeout", "length", "wide", "narrow")
    widths = (6, 8, 8, 7, 8, 7, 6, 7)
    lines = [" ".join(f"{h:>{w}}" for h, w in zip(head, widths))]
    for i, b in enumerate(table.beta.tolist()):
        for j, s in enumerate(table.sigma2.tolist()):
            lines.append(
                f"{b:6g} {s:8.2g} {table.success[i, j]:8.2f} {table.crash[i, j]:7.2f} "
                f"{table.timeout[i, j]:8.2f} {table.length[i, j]:7.3f} {table.wide[i, j]:6.2f} "
                f"{table.narrow[i, j]:7.2f}"
            )
    lines.append(f"{table.trials} trials per cell, {table.seconds:.1f} s")
    return "\n".join(lines)


def double_slit_figure(rollouts, betas: tuple[float, float], path: Path, generator=None, paths: int = 25) -> Path:
    """Weighted trajectory densities for two β values with resampled paths (the paper's Fig. 1)."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 2, figsize=(9, 4.3), dpi=110)
    pts = rollouts.paths.reshape(-1, 2).cpu()
    # Count each path's points only until it is absorbed at the goal (it stays put afterwards).
    first = torch.ones_like(rollouts.paths[:, :1, 0], dtype=torch.bool)
    moved = torch.cat((first, (rollouts.paths[:, 1:] != rollouts.paths[:, :-1]).any(-1)), 1)
    for ax, b in zip(axes, betas):
        w = log_weights(rollouts.cost, torch.tensor(b, dtype=rollouts.cost.dtype)).exp()
        per_point = (w[:, None] * moved.to(w)).reshape(-1).cpu()
        xy = (pts[:, 0].numpy(), pts[:, 1].numpy())
        ax.hist2d(*xy, bins=60, range=[[0, 1], [0, 1]], weights=per_point.numpy(), cmap="Blues")
        idx = torch.multinomial(w, paths, replacement=True, generator=generator)
        for k in idx.tolist():
            ax.plot(rollouts.paths[k, :, 0].cpu(), rollouts.paths[k, :, 1].cpu(), lw=0.6, color="k", alpha=0.5)
        for box in DOUBLE_SLIT_OBSTACLES:
            ax.add_patch(Rectangle(box[:2], box[2] - box[0], box[3] - box[1], color="0.3"))
        g = DOUBLE_SLIT_GOAL
        ax.add_patch(Rectangle(g[:2], g[2] - g[0], g[3] - g[1], color="tab:green", alpha=0.4))
        ax.plot(*DOUBLE_SLIT_START, "o", color="tab:red")
        p_wide = float((w * rollouts.wide.to(w)).sum())
        ax.set_title(f"β = {b:g}: P(wide slit) = {p_wide:.2f}", fontsize=10)
        ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal")
    fig.suptitle(f"{len(rollouts.cost)} successful prior roll-outs of {rollouts.n_rollouts:,}", fontsize=10)
    return save_figure(fig, path)


def _route_line(row: dict) -> str:
    return (
        f"beta={row['beta']:g}: P(wide)={row['p_wide_slit']:.3f} ± {row['p_wide_slit_se']:.3f}, "
        f"mean length {row['cost_mean']:.4f}, ESS {row['ess']:.1f}"
    )


def runner_task(
    out_dir: Path,
    *,
    successes: int = 2000,
    betas: list[float] = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0),
    closed_loop: bool = False,
    sigma2: list[float] = (0.0, 1e-4, 1e-3),
    trials: int = 50,
    samples: int = 1024,
    backend: str = "auto",
    compile: bool = True,
    goal_rule: str = "endpoint",
    seed: int = 0,
) -> dict:
    """The double-slit experiment as the runner's task (``task.*`` are these arguments).

    Args:
        out_dir: the job's folder (the runner's).
        successes: prior roll-outs to collect that reach the goal.
        betas: the β values to weight them for (non-negative); the figure shows the first and last.
        closed_loop: also run receding-horizon importance sampling over ``sigma2`` (``trials`` closed
            loops each, ``samples`` per step), written to ``closed_loop.csv``.
        backend: how the prior roll-outs run (:func:`prior_rollouts`): ``"auto"`` (the C++ kernel
            where it builds), ``"native"``, ``"compiled"`` or ``"eager"``.
        compile: compile the path-length cost of the closed loop's samplers (faster after seconds
            of compilation).
        goal_rule: the paper code's "endpoint" or "segment" (a segment entering the goal counts).
        seed: of every draw.

    Returns:
        The ``metrics.csv`` rows, a summary, TensorBoard series, the figure and a text.

    Raises:
        ValueError: a setting out of range, named.
    """
    if successes < 1:
        raise ValueError(f"successes: expected a positive integer, got {successes}")
    if not betas or any(not b >= 0 for b in betas):
        raise ValueError(f"betas: expected non-negative values, got {list(betas)}")
    if goal_rule not in GOAL_RULES:
        raise ValueError(f"goal_rule: expected one of {', '.join(GOAL_RULES)}, got {goal_rule!r}")
    betas, sigma2 = list(betas), list(sigma2)
    gen = torch.Generator().manual_seed(seed)
    roll = prior_rollouts(double_slit(goal_rule=goal_rule), successes, gen, backend=backend)
    rows = route_rows(roll, route_statistics(roll, torch.tensor(betas)))
    figure = double_slit_figure(roll, (float(betas[0]), float(betas[-1])), out_dir / "figure1.png", gen)
    summary = {"goal_rule": goal_rule, "rollouts_per_s": roll.n_rollouts / roll.seconds, "seconds": roll.seconds}
    series = {
        "double_slit/p_wide_slit": [r["p_wide_slit"] for r in rows],
        "double_slit/ess": [r["ess"] for r in rows],
        "double_slit/beta": betas,
    }
    text = [
        f"{len(roll.cost)} successes of {roll.n_rollouts:,} roll-outs ({summary['rollouts_per_s']:,.0f}/s), "
        f"goal rule {goal_rule}",
        *(_route_line(r) for r in rows),
    ]
    if closed_loop:
        setup = double_slit(compile=compile, goal_rule=goal_rule)
        grid = (torch.tensor(betas), torch.tensor(sigma2))
        loop = closed_loop_study(setup, *grid, trials=trials, num_samples=samples, seed=seed)
        atomic_write_csv(out_dir / "closed_loop.csv", loop.rows())
        for j, s in enumerate(sigma2):
            series[f"closed_loop/success/sigma2={s:g}"] = loop.success[:, j].tolist()
            series[f"closed_loop/wide/sigma2={s:g}"] = loop.wide[:, j].tolist()
        text.insert(0, format_closed_loop(loop))
    return {"rows": rows, "summary": summary, "series": series, "figure": figure, "text": "\n".join(text)}

"""The paper's double slit (Fig. 1): the geometry, goal and start, the problem with its prior, and
the route a path takes (the height at which it crosses the wall)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.costs import PathLengthCost
from torchbr.problem import Problem
from torchbr.systems.workspace import BoxWorkspace

#: The paper's double slit: a wall at x ∈ [0.475, 0.525] with pieces y ∈ [0, 0.1], [0.13, 0.53],
#: [0.9, 1]; the narrow slit is y ∈ [0.10, 0.13], the wide slit y ∈ [0.53, 0.90].
DOUBLE_SLIT_OBSTACLES = ((0.475, 0.0, 0.525, 0.1), (0.475, 0.13, 0.525, 0.53), (0.475, 0.9, 0.525, 1.0))
DOUBLE_SLIT_GOAL = (0.7625, 0.0, 1.0, 0.2)
DOUBLE_SLIT_START = (0.15, 0.4)
WIDE_SLIT = (0.53, 0.90)
NARROW_SLIT = (0.10, 0.13)
WALL_X = 0.5


@dataclass
class DoubleSlit:
    """The double slit's problem, its prior N(0, v I) per step (T,) and its start (3,)."""

    problem: Problem
    prior: MultivariateNormal
    start: torch.Tensor


def double_slit(
    dtype=torch.float32,
    device=None,
    *,
    horizon: int = 100,
    prior_var: float = 0.0008,
    compile: bool = False,
    goal_rule: str = "endpoint",
) -> DoubleSlit:
    """The paper's geometry, goal, start, prior N(0, 0.0008 I) per step and horizon 100.

    Args:
        dtype, device: of every tensor.
        horizon: T, the number of inputs.
        prior_var: the prior's per-coordinate input variance.
        compile: compile the workspace step that evaluates input sequences (for the samplers).
        goal_rule: as for :class:`~torchbr.systems.workspace.BoxWorkspace`: the paper code's
            "endpoint" (a step arrives when its end point is in the goal), or "segment".
    """
    workspace = BoxWorkspace(
        torch.tensor(DOUBLE_SLIT_OBSTACLES, dtype=dtype, device=device),
        torch.tensor(DOUBLE_SLIT_GOAL, dtype=dtype, device=device),
        goal_rule=goal_rule,
    )
    problem = Problem(workspace, PathLengthCost(workspace, compile=compile), horizon)
    prior = MultivariateNormal(
        torch.zeros(horizon, 2, dtype=dtype, device=device),
        prior_var * torch.eye(2, dtype=dtype, device=device).expand(horizon, 2, 2),
    )
    start = torch.tensor(DOUBLE_SLIT_START + (0.0,), dtype=dtype, device=device)
    return DoubleSlit(problem, prior, start)


def crossing_height(paths: torch.Tensor, x: float = WALL_X) -> torch.Tensor:
    """y where each path (..., T+1, 2) first crosses the vertical line at x (linear interpolation),
    shape (...); NaN for a path that never crosses."""
    px, py = paths[..., 0], paths[..., 1]
    crosses = (px[..., :-1] < x) & (px[..., 1:] >= x)
    first = torch.where(crosses.any(-1), crosses.float().argmax(-1), torch.full(px.shape[:-1], -1, device=px.device))
    i = first.clamp_min(0)[..., None]
    x0, x1 = px.gather(-1, i)[..., 0], px.gather(-1, i + 1)[..., 0]
    y0, y1 = py.gather(-1, i)[..., 0], py.gather(-1, i + 1)[..., 0]
    y = y0 + (x - x0) / (x1 - x0).clamp_min(1e-12) * (y1 - y0)
    return torch.where(first >= 0, y, torch.full_like(y, math.nan))


def through(y: torch.Tensor, slit: tuple[float, float]) -> torch.Tensor:
    """Whether crossing heights y (...) lie in a slit (lo, hi), shape (...) (False for NaN)."""
    return (y >= slit[0]) & (y <= slit[1])


def goal_drift_proposal(setup: DoubleSlit, scale: float = 2.0) -> MultivariateNormal:
    """A proposal for importance sampling in closed loop: per-step drift from the start to the
    goal's centre over the horizon, ``scale`` × the prior's covariance. Weights correct it back
    to the prior, so it changes the variance of the estimate, not its target."""
    T = setup.problem.horizon
    g = torch.tensor(DOUBLE_SLIT_GOAL, dtype=setup.start.dtype, device=setup.start.device)
    drift = ((g[:2] + g[2:]) / 2 - setup.start[:2]) / T
    return MultivariateNormal(drift.expand(T, 2), scale * setup.prior.covariance_matrix)
